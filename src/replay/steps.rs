//! Control steps assembled from the roles read from a bag ([`super::bag::read_roles`]).
//!
//! Steps ([`assemble_steps`]): when the observation and a command both carry episode/step
//! fields, the command for step (e, k) is the first one stamped (e, k). Otherwise each command is
//! given to the nearest preceding observation (its own time minus at most
//! [`BagOptions::match_tolerance_ns`]): the observation it answers. Times are header stamps when
//! both sides carry non-zero ones, else the bag's log times. Observations without episode/step
//! fields are numbered episode = the bag's index in the list, step = their order in the bag.

use std::collections::HashMap;

use super::bag::{nonzero, BagOptions, BagRoles, Sample};

/// One control step assembled from a bag: the state and the commands that answer it.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The observation's log time (ns): decisions are written with it.
    pub log_time: u64,
    /// The observation's header stamp (ns), or its log time when it has none.
    pub stamp: u64,
    pub episode: u32,
    pub step: u32,
    pub state: Vec<f64>,
    pub novice: Option<Vec<f64>>,
    pub expert: Option<Vec<f64>>,
}

/// Assembles the steps of one bag (see the module docs for the matching rules).
/// `bag_index` numbers the episode of observations that carry none.
pub fn assemble_steps(bag: &BagRoles, bag_index: u32, opts: &BagOptions) -> Vec<Step> {
    if bag.observations.is_empty() {
        // An arbiter recording without an observation topic: its queries are the steps.
        return bag
            .queries
            .iter()
            .map(|(t, q)| Step {
                log_time: *t,
                stamp: nonzero(q.header.stamp.as_nanos()).unwrap_or(*t),
                episode: q.episode,
                step: q.step,
                state: q.observation.clone(),
                novice: (!q.novice_action.is_empty()).then(|| q.novice_action.clone()),
                expert: Some(q.expert_action.clone()),
            })
            .collect();
    }
    let has_keys = bag
        .observations
        .iter()
        .all(|o| o.episode.is_some() && o.step.is_some());
    let mut steps: Vec<Step> = bag
        .observations
        .iter()
        .enumerate()
        .map(|(i, o)| Step {
            log_time: o.log_time,
            stamp: o.stamp.unwrap_or(o.log_time),
            episode: if has_keys {
                o.episode.unwrap_or(0)
            } else {
                bag_index
            },
            step: if has_keys {
                o.step.unwrap_or(0)
            } else {
                i as u32
            },
            state: o.data.clone(),
            novice: None,
            expert: None,
        })
        .collect();
    let novice = match_commands(&bag.observations, &bag.novice, has_keys, opts);
    let expert = match_commands(&bag.observations, &bag.expert, has_keys, opts);
    for (i, s) in steps.iter_mut().enumerate() {
        s.novice = novice[i].map(|j| bag.novice[j].data.clone());
        s.expert = expert[i].map(|j| bag.expert[j].data.clone());
    }
    // Queries fill expert labels the expert topic lacks (same episode and step).
    if has_keys && !bag.queries.is_empty() {
        let mut by_key: HashMap<(u32, u32), usize> = HashMap::new();
        for (i, s) in steps.iter().enumerate() {
            by_key.entry((s.episode, s.step)).or_insert(i);
        }
        for (_, q) in &bag.queries {
            if let Some(&i) = by_key.get(&(q.episode, q.step)) {
                if steps[i].expert.is_none() {
                    steps[i].expert = Some(q.expert_action.clone());
                }
            }
        }
    }
    steps
}

/// For each observation, the index of the command that answers it.
fn match_commands(
    obs: &[Sample],
    cmds: &[Sample],
    obs_keys: bool,
    opts: &BagOptions,
) -> Vec<Option<usize>> {
    let mut out = vec![None; obs.len()];
    if cmds.is_empty() {
        return out;
    }
    let cmd_keys = cmds.iter().all(|c| c.episode.is_some() && c.step.is_some());
    if obs_keys && cmd_keys {
        let mut by_key: HashMap<(u32, u32), usize> = HashMap::with_capacity(cmds.len());
        for (j, c) in cmds.iter().enumerate() {
            if let (Some(e), Some(k)) = (c.episode, c.step) {
                by_key.entry((e, k)).or_insert(j);
            }
        }
        for (i, o) in obs.iter().enumerate() {
            if let (Some(e), Some(k)) = (o.episode, o.step) {
                out[i] = by_key.get(&(e, k)).copied();
            }
        }
        return out;
    }
    let stamps = obs.iter().all(|o| o.stamp.is_some()) && cmds.iter().all(|c| c.stamp.is_some());
    let t = |s: &Sample| {
        if stamps {
            s.stamp.unwrap_or(s.log_time)
        } else {
            s.log_time
        }
    };
    let mut order: Vec<usize> = (0..obs.len()).collect();
    order.sort_by_key(|&i| t(&obs[i]));
    let times: Vec<u64> = order.iter().map(|&i| t(&obs[i])).collect();
    for (j, c) in cmds.iter().enumerate() {
        let tc = t(c);
        let n = times.partition_point(|&to| to <= tc);
        if n == 0 {
            continue;
        }
        let slot = order[n - 1];
        if tc - times[n - 1] <= opts.match_tolerance_ns && out[slot].is_none() {
            out[slot] = Some(j);
        }
    }
    out
}
