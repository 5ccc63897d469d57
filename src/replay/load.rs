//! Loading the bags of one replay or training run, and the training sets made from them.

use std::path::PathBuf;

use crate::core::dataset::Dataset;
use crate::core::rng;
use crate::msgs::{Decision, QueriedSample};
use crate::replay::bag::{read_roles, BagError, BagOptions};
use crate::replay::steps::{assemble_steps, Step};

/// The steps of several bags, in order.
#[derive(Debug, Clone, Default)]
pub struct Loaded {
    pub steps: Vec<Step>,
    /// Per bag: its queries (the arbiter's recorded D).
    pub queries: Vec<Vec<QueriedSample>>,
    /// Per bag: its steps (indices into `steps`).
    pub bag_steps: Vec<std::ops::Range<usize>>,
    /// Decisions recorded in the bags.
    pub recorded: Vec<Decision>,
    /// Some bag had a novice command topic.
    pub has_novice_topic: bool,
    pub bags: usize,
    pub truncated: usize,
    pub warnings: Vec<String>,
    pub messages: usize,
}

/// Reads every bag (files or rosbag2 directories) and assembles its steps. `on_bag` is told
/// each bag's path as it is read (for progress).
pub fn load_bags(
    paths: &[PathBuf],
    opts: &BagOptions,
    on_bag: &mut dyn FnMut(&str),
) -> Result<Loaded, BagError> {
    let mut l = Loaded::default();
    for (i, p) in paths.iter().enumerate() {
        on_bag(&p.display().to_string());
        let b = read_roles(p, opts)?;
        let start = l.steps.len();
        l.steps.extend(assemble_steps(&b, i as u32, opts));
        l.bag_steps.push(start..l.steps.len());
        l.has_novice_topic |= b.novice_topic.is_some();
        l.truncated += b.truncated as usize;
        l.warnings.extend(b.warnings);
        l.messages += b.messages;
        l.recorded.extend(b.decisions.into_iter().map(|(_, d)| d));
        l.queries
            .push(b.queries.into_iter().map(|(_, q)| q).collect());
        l.bags += 1;
    }
    Ok(l)
}

/// Whether a step is held out of on-the-fly training, for calibration: a deterministic coin of
/// probability `fraction` keyed by (seed, episode, step).
pub fn held_out(seed: u64, episode: u32, step: u32, fraction: f64) -> bool {
    if fraction <= 0.0 {
        return false;
    }
    let key = rng::derive(rng::step_key(seed, episode, step), 0xCA11_B8A7);
    ((key >> 11) as f64 / (1u64 << 53) as f64) < fraction
}

/// A training set: the (state, expert action) pairs of `steps` that pass `keep`. Pairs of the
/// wrong length or with non-finite values are skipped and counted.
pub fn dataset_from_steps<'a>(
    steps: impl IntoIterator<Item = &'a Step>,
    keep: impl Fn(&Step) -> bool,
) -> (Option<Dataset>, usize) {
    let mut data: Option<Dataset> = None;
    let mut skipped = 0;
    for s in steps {
        let Some(a) = s.expert.as_deref() else {
            continue;
        };
        if !keep(s) {
            continue;
        }
        let d = data.get_or_insert_with(|| Dataset::new(s.state.len(), a.len()));
        if d.push(&s.state, a).is_err() {
            skipped += 1;
        }
    }
    (data, skipped)
}

/// The training set of `bagger train`: for each bag its recorded queries (the arbiter's D);
/// for a bag without queries, its expert-labelled steps.
pub fn training_set(l: &Loaded) -> (Option<Dataset>, usize) {
    let mut data: Option<Dataset> = None;
    let mut skipped = 0;
    for (i, qs) in l.queries.iter().enumerate() {
        if qs.is_empty() {
            let steps = &l.steps[l.bag_steps[i].clone()];
            for s in steps {
                if let Some(a) = s.expert.as_deref() {
                    let d = data.get_or_insert_with(|| Dataset::new(s.state.len(), a.len()));
                    if d.push(&s.state, a).is_err() {
                        skipped += 1;
                    }
                }
            }
        } else {
            for q in qs {
                let d = data.get_or_insert_with(|| {
                    Dataset::new(q.observation.len(), q.expert_action.len())
                });
                if d.push(&q.observation, &q.expert_action).is_err() {
                    skipped += 1;
                }
            }
        }
    }
    (data, skipped)
}
