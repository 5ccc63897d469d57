//! The arbiter's side of the fleet (`learner: fleet`), without DDS: [`FleetClient`] numbers
//! the robot's durable queries (seq 1, 2, ..., resumed from the arbiter's bag), keeps them
//! until the learner's FleetAck covers them and resends the rest every second, makes the
//! FleetProgress of each episode END, holds the END while the learner's round is not done
//! (lockstep; at most `learner_timeout_ms`, then "learner away"), and decodes the learner's
//! FleetModel, to swap in at the episode boundary (lockstep) or at once (real time).
//!
//! [`crate::ros::arbiter_node::ArbiterNode`] holds one when `learner` is `fleet` and calls it
//! from a few hooks; the logic is here.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use ros2_client::ParameterValue;

use crate::core::model::Model;
use crate::msgs::{FleetAck, FleetModel, FleetProgress, FleetQuery, Header, QueriedSample};
use crate::ros::params::{Constraint, ParamError, ParamSet, ParamSpec, Range};
use crate::ros::RosError;

/// How often unacknowledged queries are sent again.
pub const RESEND_INTERVAL: Duration = Duration::from_secs(1);
/// The most queries resent at once (the topic's history depth).
pub const RESEND_MAX: usize = super::QUERIES_DEPTH;

/// The arbiter's fleet parameters (appended to `arbiter_params::param_specs`).
pub fn param_specs() -> Vec<ParamSpec> {
    vec![
        ParamSpec {
            name: "learner",
            default: ParameterValue::String("local".into()),
            description: "local: the arbiter trains on its own D; fleet: it sends its queries to bagger learner (/fleet/queries) and gates with the fleet's model (/fleet/model)",
            runtime: false,
            constraint: Constraint::OneOf(&["local", "fleet"]),
        },
        // `robot_name` is declared once, by arbiter_params (fleet-alloc's ExpertRequest.robot uses it too).
        ParamSpec {
            name: "learner_timeout_ms",
            default: ParameterValue::Double(60_000.0),
            description: "learner fleet, mode lockstep: the longest an episode END waits for the learner's round, then it goes on with the last model",
            runtime: false,
            constraint: Constraint::Number {
                range: Range::above(0.0, crate::ros::arbiter_params::MAX_MS),
                unit: "ms",
            },
        },
    ]
}

/// The arbiter's fleet settings.
#[derive(Debug, Clone, PartialEq)]
pub struct FleetConfig {
    /// `learner: fleet`.
    pub enabled: bool,
    /// Empty: from the node's name ([`robot_name_of`]).
    pub robot_name: String,
    pub timeout: Duration,
}

impl FleetConfig {
    pub fn from_params(p: &ParamSet) -> Result<FleetConfig, RosError> {
        let ms = p.f64("learner_timeout_ms")?;
        Ok(FleetConfig {
            enabled: p.string("learner")? == "fleet",
            robot_name: p.string("robot_name")?,
            timeout: Duration::try_from_secs_f64(ms / 1e3).map_err(|e| {
                RosError::Params(ParamError::Value {
                    name: "learner_timeout_ms".into(),
                    what: e.to_string(),
                })
            })?,
        })
    }
}

/// The robot's default name from the node's fully qualified name: `/robot_0/bagger_arbiter`
/// gives `robot_0`, `/a/b/bagger_arbiter` gives `a/b`, `/bagger_arbiter` gives `bagger_arbiter`.
pub fn robot_name_of(fqn: &str) -> String {
    let trimmed = fqn.trim_start_matches('/');
    match trimmed.rsplit_once('/') {
        Some((ns, _)) if !ns.is_empty() => ns.to_owned(),
        _ => trimmed.to_owned(),
    }
}

/// A FleetModel that could not be used.
#[derive(Debug, thiserror::Error)]
pub enum FleetModelError {
    #[error("format {0:?}, expected {FORMAT}", FORMAT = FleetModel::FORMAT_MODEL_V1)]
    Format(String),
    #[error("model {version}: {error}")]
    Decode { version: u64, error: String },
    #[error("model {version} is {got_obs}->{got_act}, this arbiter {obs}->{act}")]
    Shape {
        version: u64,
        got_obs: usize,
        got_act: usize,
        obs: usize,
        act: usize,
    },
}

/// A decoded fleet model and the k it comes with (NaN: the arbiter's own).
#[derive(Debug, Clone)]
pub struct FleetUpdate {
    pub model: Model,
    pub k: f64,
    pub round: i64,
}

/// The arbiter's fleet state; see the module docs.
pub struct FleetClient {
    robot: String,
    timeout: Duration,
    lockstep: bool,
    obs_dim: usize,
    act_dim: usize,
    /// The last seq given out.
    seq: u64,
    unacked: BTreeMap<u64, FleetQuery>,
    acked: u64,
    round_done: i64,
    /// An ack has come: the learner's state is known (resends wait for it).
    heard: bool,
    last_resend: Option<Instant>,
    /// The END waiting for the learner's round, and since when.
    waiting: Option<(u32, Instant)>,
    pending: Option<FleetUpdate>,
    /// The newest model version received, used or refused (older ones, a latched one again,
    /// are ignored).
    newest: u64,
    /// The model version of the learner's last ack: an END goes on only once that model is
    /// here too (the ack may overtake its model: two topics).
    ack_version: u64,
    timeouts: u64,
}

impl FleetClient {
    /// `resumed`: the queries of the arbiter's bag, in order: they are seqs 1..=n, sent again
    /// unless the learner's first ack covers them.
    pub fn new(
        robot: String,
        timeout: Duration,
        lockstep: bool,
        obs_dim: usize,
        act_dim: usize,
        resumed: &[QueriedSample],
    ) -> FleetClient {
        let mut c = FleetClient {
            robot,
            timeout,
            lockstep,
            obs_dim,
            act_dim,
            seq: 0,
            unacked: BTreeMap::new(),
            acked: 0,
            round_done: -1,
            heard: false,
            last_resend: None,
            waiting: None,
            pending: None,
            newest: 0,
            ack_version: 0,
            timeouts: 0,
        };
        for q in resumed {
            c.query(q);
        }
        c
    }

    /// A query became durable in the arbiter's bag: the FleetQuery to publish.
    pub fn query(&mut self, q: &QueriedSample) -> FleetQuery {
        self.seq += 1;
        let fq = FleetQuery {
            header: Header::now(""),
            robot: self.robot.clone(),
            seq: self.seq,
            sample: q.clone(),
        };
        self.unacked.insert(self.seq, fq.clone());
        fq
    }

    /// The FleetProgress of the END of `episode`.
    #[allow(clippy::too_many_arguments)]
    pub fn progress(
        &self,
        episode: u32,
        episode_return: f64,
        length: u32,
        queries: u64,
        expert_steps: u64,
        idle_steps: u64,
    ) -> FleetProgress {
        let c = |x: u64| u32::try_from(x).unwrap_or(u32::MAX);
        FleetProgress {
            header: Header::now(""),
            robot: self.robot.clone(),
            episode,
            last_seq: self.seq,
            episode_return,
            length,
            queries: c(queries),
            expert_steps: c(expert_steps),
            idle_steps: c(idle_steps),
        }
    }

    /// At the END of `episode`: `true` when it may count as processed now (real time, or the
    /// learner's round is already done); else the END waits ([`Self::on_ack`], [`Self::poll`]).
    pub fn end_episode(&mut self, episode: u32, now: Instant) -> bool {
        if !self.lockstep || self.round_covers(episode) {
            return true;
        }
        self.waiting = Some((episode, now));
        false
    }

    /// The learner's round covers `episode`, and its model is here.
    fn round_covers(&self, episode: u32) -> bool {
        self.round_done >= i64::from(episode) && self.newest >= self.ack_version
    }

    /// The waiting END, when it may go on now.
    pub fn try_release(&mut self) -> Option<u32> {
        match self.waiting {
            Some((e, _)) if self.round_covers(e) => {
                self.waiting = None;
                Some(e)
            }
            _ => None,
        }
    }

    /// A FleetAck: drops the acknowledged queries; the waiting END when its round is done and
    /// the round's model has come.
    pub fn on_ack(&mut self, a: &FleetAck) -> Option<u32> {
        if a.robots.len() != a.acked_seq.len() {
            log::warn!(
                "fleet ack with {} robots and {} seqs: ignored",
                a.robots.len(),
                a.acked_seq.len()
            );
            return None;
        }
        self.heard = true;
        // A restarted learner may know less than before: what it has is what counts.
        self.acked = a.acked(&self.robot);
        let acked = self.acked;
        self.unacked.retain(|s, _| *s > acked);
        self.round_done = a.round_done;
        self.ack_version = a.model_version;
        self.try_release()
    }

    /// A FleetModel: decoded and checked; `Ok(Some)` to swap in now (real time, or at the
    /// boundary the arbiter waits at), `Ok(None)` when it is kept for the next boundary
    /// ([`Self::take_pending`]) or is not newer than the last one.
    pub fn on_model(&mut self, m: &FleetModel) -> Result<Option<FleetUpdate>, FleetModelError> {
        if m.model_version <= self.newest {
            return Ok(None);
        }
        // Refused or not, this version is done with: an END does not wait for it.
        self.newest = m.model_version;
        if m.format != FleetModel::FORMAT_MODEL_V1 {
            return Err(FleetModelError::Format(m.format.clone()));
        }
        let model = Model::from_bytes(&m.model).map_err(|e| FleetModelError::Decode {
            version: m.model_version,
            error: e.to_string(),
        })?;
        if model.obs_dim() != self.obs_dim || model.act_dim() != self.act_dim {
            return Err(FleetModelError::Shape {
                version: m.model_version,
                got_obs: model.obs_dim(),
                got_act: model.act_dim(),
                obs: self.obs_dim,
                act: self.act_dim,
            });
        }
        let u = FleetUpdate {
            model,
            k: m.k,
            round: m.round,
        };
        if !self.lockstep || self.waiting.is_some() {
            self.pending = None;
            return Ok(Some(u));
        }
        self.pending = Some(u);
        Ok(None)
    }

    /// The model kept for the episode boundary, if any.
    pub fn take_pending(&mut self) -> Option<FleetUpdate> {
        self.pending.take()
    }

    /// The clock: the queries to send again (every [`RESEND_INTERVAL`], once the learner has
    /// been heard), and the waiting END when `learner_timeout_ms` passed without its round.
    pub fn poll(&mut self, now: Instant) -> (Vec<FleetQuery>, Option<u32>) {
        let mut resend = Vec::new();
        let due = self
            .last_resend
            .is_none_or(|t| now.saturating_duration_since(t) >= RESEND_INTERVAL);
        if self.heard && due && !self.unacked.is_empty() {
            self.last_resend = Some(now);
            resend = self.unacked.values().take(RESEND_MAX).cloned().collect();
        }
        let mut released = None;
        if let Some((e, since)) = self.waiting {
            if now.saturating_duration_since(since) >= self.timeout {
                self.waiting = None;
                self.timeouts += 1;
                released = Some(e);
            }
        }
        (resend, released)
    }

    /// The robot's name in the fleet.
    pub fn robot(&self) -> &str {
        &self.robot
    }
    /// The last seq given out.
    pub fn last_seq(&self) -> u64 {
        self.seq
    }
    /// Seqs the learner has not acknowledged.
    pub fn unacked(&self) -> usize {
        self.unacked.len()
    }
    /// The learner's last round done, as last heard.
    pub fn round_done(&self) -> i64 {
        self.round_done
    }
    /// The END waiting for the learner, if any.
    pub fn waiting(&self) -> Option<u32> {
        self.waiting.map(|(e, _)| e)
    }
    /// Ends that went on without the learner.
    pub fn timeouts(&self) -> u64 {
        self.timeouts
    }
    pub fn timeout(&self) -> Duration {
        self.timeout
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_names_from_the_node_name() {
        assert_eq!(robot_name_of("/robot_0/bagger_arbiter"), "robot_0");
        assert_eq!(robot_name_of("/site/a/bagger_arbiter"), "site/a");
        assert_eq!(robot_name_of("/bagger_arbiter"), "bagger_arbiter");
    }
}
