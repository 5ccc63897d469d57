//! The arbiter's standard-interface front (`io: standard`), without DDS: steps numbered here,
//! ticks, the freshest-command matching, the lock, and episodes framed by the
//! `~/start_episode` / `~/end_episode` services. It drives an [`ArbiterNode`] with the
//! stamped messages that node knows, so gating, recording, Decisions, status and diagnostics
//! are the same as in bagger mode.
//!
//! Per tick of an open episode (a state message with `tick: state`, the timer with `tick:
//! timer`) the front opens step `k` (0, 1, ... in the episode) with the state as the
//! observation, then:
//! - `tick: state`: the first novice and expert commands that arrive after the state are the
//!   step's (stamped `(episode, k)`), but not one sent before the state was (by the DDS
//!   source timestamps: a late answer to the previous state); the arbiter waits for them as in bagger mode (timeouts,
//!   `step_deadline_ms` in realtime) and the next state closes the step if it is still open;
//! - `tick: timer`: the freshest novice and expert commands received within their timeouts
//!   (`novice_timeout_ms`, `expert_timeout_ms`) are the step's, and it is decided at once; a
//!   state older than `state_timeout_ms` is stale: the safe command goes out.
//!
//! Exactly one command per tick: outside an episode, for an unusable state message (missing
//! joint, NaN, wrong length) and for a stale state the safe command (`safe_command`, else
//! zero) goes out with no Decision; inside one the arbiter's. While the lock (std_msgs/Bool on
//! `lock_topic`) is true, has never been heard, or has been silent for `lock_timeout_ms`, the
//! command goes out as the safe one and its Decision says FALLBACK, reason `locked`.
//!
//! Float64MultiArray and Twist carry no policy version: a novice command is taken as made by
//! the model in force when it arrives.

use std::time::{Duration, Instant};

use super::arbiter_node::{ArbiterNode, Outputs};
use super::standard_io::{AdapterError, StandardConfig, Tick};
use crate::msgs::{Command, EpisodeEvent, Header, Observation};

/// An open episode.
#[derive(Debug, Clone, Copy)]
struct Open {
    episode: u32,
    /// Steps opened so far (the next step's number).
    steps: u32,
    episode_return: Option<f64>,
    /// The source timestamp (ns) of the state that opened the last step.
    opened_at: Option<i64>,
}

/// Counts of the front's own outputs (the arbiter counts the steps it decides).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrontCounts {
    /// Ticks: state messages (tick state) or timer ticks (tick timer).
    pub ticks: u64,
    /// Safe commands sent outside an episode.
    pub outside_episode: u64,
    /// Safe commands sent for an unusable or stale state.
    pub bad_state: u64,
    /// Steps opened while the lock held.
    pub locked: u64,
    /// Commands (tick state) sent before the open step's state: answers to an earlier state.
    pub sent_before_state: u64,
}

/// A service's answer (std_srvs/Trigger's response).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Answer {
    pub success: bool,
    pub message: String,
}

/// See the module docs.
pub struct StandardFront {
    cfg: StandardConfig,
    open: Option<Open>,
    next_episode: u32,
    latest_state: Option<(Vec<f64>, Instant)>,
    novice: Option<(Vec<f64>, Instant)>,
    expert: Option<(Vec<f64>, Instant)>,
    /// The lock's last value and when it came.
    lock: Option<(bool, Instant)>,
    last_return: Option<f64>,
    counts: FrontCounts,
    frame_id: String,
    /// Tick state: the last command that came while no step waited (data, sent).
    early_novice: Option<(Vec<f64>, Option<i64>)>,
    early_expert: Option<(Vec<f64>, Option<i64>)>,
}

impl StandardFront {
    /// A front for `node`: its first episode is the one after the recording's last.
    pub fn new(cfg: StandardConfig, node: &ArbiterNode) -> StandardFront {
        let next = u32::try_from(node.last_episode_processed() + 1).unwrap_or(0);
        StandardFront {
            cfg,
            open: None,
            next_episode: next,
            latest_state: None,
            novice: None,
            expert: None,
            lock: None,
            last_return: None,
            counts: FrontCounts::default(),
            frame_id: node.settings().frame_id.clone(),
            early_novice: None,
            early_expert: None,
        }
    }

    pub fn config(&self) -> &StandardConfig {
        &self.cfg
    }
    pub fn counts(&self) -> FrontCounts {
        self.counts
    }
    /// The open episode and the steps opened in it.
    pub fn episode(&self) -> Option<(u32, u32)> {
        self.open.map(|o| (o.episode, o.steps))
    }

    /// Whether the lock holds at `now`.
    pub fn locked(&self, now: Instant) -> bool {
        if self.cfg.lock_topic.is_none() {
            return false;
        }
        match self.lock {
            None => true,
            Some((set, at)) => set || now.saturating_duration_since(at) > self.cfg.lock_timeout,
        }
    }

    /// Brings the node's lock up to date; call before anything that may emit a command.
    pub fn refresh(&mut self, node: &mut ArbiterNode, now: Instant) {
        let locked = self.locked(now);
        node.set_lock(locked.then(|| node.safe_command()));
    }

    /// A state message, adapted (`Err`: the adapter's reason); `sent`: its source timestamp
    /// (ns), when DDS gave one.
    pub fn on_state(
        &mut self,
        node: &mut ArbiterNode,
        state: Result<Vec<f64>, AdapterError>,
        sent: Option<i64>,
        now: Instant,
        out: &mut dyn Outputs,
    ) {
        let tick = self.cfg.tick == Tick::State;
        match state {
            Ok(v) => {
                if tick {
                    self.counts.ticks += 1;
                    self.step(node, v.clone(), sent, now, out);
                }
                self.latest_state = Some((v, now));
            }
            Err(e) => {
                node.on_malformed("state", &format_args!("{e}"));
                if tick {
                    self.counts.ticks += 1;
                    self.counts.bad_state += 1;
                    self.safe(node, out);
                }
            }
        }
    }

    /// The control timer (`tick: timer`).
    pub fn on_timer(&mut self, node: &mut ArbiterNode, now: Instant, out: &mut dyn Outputs) {
        if self.cfg.tick != Tick::Timer {
            return;
        }
        self.counts.ticks += 1;
        let fresh = self
            .latest_state
            .as_ref()
            .filter(|(_, at)| now.saturating_duration_since(*at) <= self.cfg.state_timeout)
            .map(|(v, _)| v.clone());
        match fresh {
            Some(v) => self.step(node, v, None, now, out),
            None => {
                if self.open.is_some() {
                    self.counts.bad_state += 1;
                } else {
                    self.counts.outside_episode += 1;
                }
                self.safe(node, out)
            }
        }
    }

    /// A novice command (its numbers).
    pub fn on_novice(
        &mut self,
        node: &mut ArbiterNode,
        data: Vec<f64>,
        sent: Option<i64>,
        now: Instant,
        out: &mut dyn Outputs,
    ) {
        self.on_command(node, data, sent, now, out, true);
    }

    /// An expert command (its numbers).
    pub fn on_expert(
        &mut self,
        node: &mut ArbiterNode,
        data: Vec<f64>,
        sent: Option<i64>,
        now: Instant,
        out: &mut dyn Outputs,
    ) {
        self.on_command(node, data, sent, now, out, false);
    }

    /// A novice or expert command: tick state stamps it to its state's step and hands it to
    /// the node at once; both ticks keep it as the freshest.
    fn on_command(
        &mut self,
        node: &mut ArbiterNode,
        data: Vec<f64>,
        sent: Option<i64>,
        now: Instant,
        out: &mut dyn Outputs,
        novice: bool,
    ) {
        if self.cfg.tick == Tick::State {
            if let Some(c) = self.stamp(node, &data, sent, novice) {
                self.refresh(node, now);
                if novice {
                    node.on_novice(c, now, out);
                } else {
                    node.on_expert(c, now, out);
                }
            }
        }
        let slot = if novice {
            &mut self.novice
        } else {
            &mut self.expert
        };
        *slot = Some((data, now));
    }

    /// The lock topic's value.
    pub fn on_lock(&mut self, set: bool, now: Instant) {
        if self.locked(now) != set {
            log::info!("lock {}", if set { "set" } else { "released" });
        }
        self.lock = Some((set, now));
    }

    /// The episode's return (the latest before `~/end_episode` is reported).
    pub fn on_return(&mut self, r: f64) {
        self.last_return = Some(r);
        if let Some(o) = &mut self.open {
            o.episode_return = Some(r);
        }
    }

    /// The arbiter's step deadline (tick state): decides with the lock in force.
    pub fn on_deadline(&mut self, node: &mut ArbiterNode, now: Instant, out: &mut dyn Outputs) {
        self.refresh(node, now);
        node.on_deadline(now, out);
    }

    /// `~/start_episode`.
    pub fn start_episode(
        &mut self,
        node: &mut ArbiterNode,
        now: Instant,
        out: &mut dyn Outputs,
    ) -> Answer {
        if let Some(o) = self.open {
            return Answer {
                success: false,
                message: format!("episode {} is open: call end_episode first", o.episode),
            };
        }
        let e = self.next_episode;
        self.on_episode(node, event(EpisodeEvent::START, e, 0.0, 0), now, out);
        Answer {
            success: true,
            message: format!("episode {e} started"),
        }
    }

    /// `~/end_episode`: END with the return received since the start (NaN if none came).
    pub fn end_episode(
        &mut self,
        node: &mut ArbiterNode,
        now: Instant,
        out: &mut dyn Outputs,
    ) -> Answer {
        let Some(o) = self.open else {
            return Answer {
                success: false,
                message: "no episode is open: call start_episode first".to_owned(),
            };
        };
        let r = o.episode_return.unwrap_or(f64::NAN);
        self.on_episode(
            node,
            event(EpisodeEvent::END, o.episode, r, o.steps),
            now,
            out,
        );
        Answer {
            success: true,
            message: format!(
                "episode {} ended after {} steps, return {r}",
                o.episode, o.steps
            ),
        }
    }

    /// An EpisodeEvent (from the `episode` topic, or the services): passed to the node, and
    /// the front follows it.
    pub fn on_episode(
        &mut self,
        node: &mut ArbiterNode,
        ev: EpisodeEvent,
        now: Instant,
        out: &mut dyn Outputs,
    ) {
        self.refresh(node, now);
        match ev.kind {
            EpisodeEvent::START => {
                if let Some(o) = self.open {
                    if o.episode != ev.episode {
                        // A START without the END of the open episode: end it first.
                        let r = o.episode_return.unwrap_or(f64::NAN);
                        node.on_episode(event(EpisodeEvent::END, o.episode, r, o.steps), now, out);
                    }
                }
                self.open = Some(Open {
                    episode: ev.episode,
                    steps: 0,
                    episode_return: None,
                    opened_at: None,
                });
                self.next_episode = self.next_episode.max(ev.episode.saturating_add(1));
                self.last_return = None;
            }
            EpisodeEvent::END => {
                if self.open.is_some_and(|o| o.episode == ev.episode) {
                    self.open = None;
                }
                self.next_episode = self.next_episode.max(ev.episode.saturating_add(1));
            }
            _ => {}
        }
        node.on_episode(ev, now, out);
    }

    /// Opens the next step with `state`; in timer mode also decides it.
    fn step(
        &mut self,
        node: &mut ArbiterNode,
        state: Vec<f64>,
        sent: Option<i64>,
        now: Instant,
        out: &mut dyn Outputs,
    ) {
        let Some(o) = self.open.as_mut() else {
            self.counts.outside_episode += 1;
            self.safe(node, out);
            return;
        };
        let (episode, step) = (o.episode, o.steps);
        o.steps = o.steps.saturating_add(1);
        o.opened_at = sent;
        self.refresh(node, now);
        if node.lock_active() {
            self.counts.locked += 1;
        }
        let obs = Observation {
            header: Header::now(&self.frame_id),
            episode,
            step,
            data: state,
        };
        node.on_observation(obs, now, out);
        if self.cfg.tick == Tick::State {
            // Answers to this state that were taken before it (DDS hands topics over in any
            // order): sent after it, so they are its.
            let version = node.arbiter().model_version();
            for novice in [true, false] {
                let early = if novice {
                    self.early_novice.take()
                } else {
                    self.early_expert.take()
                };
                if let Some((d, Some(c))) = early {
                    if sent.is_some_and(|s| c >= s) {
                        let v = if novice { version } else { 0 };
                        let cmd = command(episode, step, v, d);
                        if novice {
                            node.on_novice(cmd, now, out);
                        } else {
                            node.on_expert(cmd, now, out);
                        }
                    }
                }
            }
        }
        if self.cfg.tick == Tick::Timer {
            let cfg = &node.settings().arbiter;
            let (nt, et) = (cfg.novice_timeout, cfg.expert_timeout);
            let version = node.arbiter().model_version();
            if let Some(d) = freshest(&self.novice, now, nt) {
                node.on_novice(command(episode, step, version, d), now, out);
            }
            if let Some(d) = freshest(&self.expert, now, et) {
                node.on_expert(command(episode, step, 0, d), now, out);
            }
            node.decide_now(now, out);
        }
    }

    /// `data` stamped for the step open now (tick state), if one is.
    fn stamp(
        &mut self,
        node: &ArbiterNode,
        data: &[f64],
        sent: Option<i64>,
        novice: bool,
    ) -> Option<Command> {
        let o = self.open?;
        let open_step = o
            .steps
            .checked_sub(1)
            .filter(|&k| node.arbiter().pending_step() == Some((o.episode, k)));
        let Some(step) = open_step else {
            // No step waits for a command: it may answer the next state, taken after it.
            let keep = Some((data.to_vec(), sent));
            if novice {
                self.early_novice = keep;
            } else {
                self.early_expert = keep;
            }
            return None;
        };
        if let (Some(cmd), Some(state)) = (sent, o.opened_at) {
            if cmd < state {
                self.counts.sent_before_state += 1;
                if self.counts.sent_before_state.is_power_of_two() {
                    log::warn!(
                        "{} command sent {:.3} ms before the state of step {step}: not its answer ({} so far)",
                        if novice { "a novice" } else { "an expert" },
                        (state - cmd) as f64 / 1e6,
                        self.counts.sent_before_state
                    );
                }
                return None;
            }
        }
        let version = if novice {
            node.arbiter().model_version()
        } else {
            0
        };
        Some(command(o.episode, step, version, data.to_vec()))
    }

    /// The safe command, no Decision.
    fn safe(&mut self, node: &ArbiterNode, out: &mut dyn Outputs) {
        let (episode, step) = self.open.map_or((0, 0), |o| (o.episode, o.steps));
        out.command(Command {
            header: Header::now(&self.frame_id),
            episode,
            step,
            model_version: 0,
            data: node.safe_command(),
        });
    }
}

fn freshest(c: &Option<(Vec<f64>, Instant)>, now: Instant, timeout: Duration) -> Option<Vec<f64>> {
    c.as_ref()
        .filter(|(_, at)| now.saturating_duration_since(*at) <= timeout)
        .map(|(d, _)| d.clone())
}

fn command(episode: u32, step: u32, model_version: u64, data: Vec<f64>) -> Command {
    Command {
        header: Header::now(""),
        episode,
        step,
        model_version,
        data,
    }
}

fn event(kind: u8, episode: u32, episode_return: f64, length: u32) -> EpisodeEvent {
    EpisodeEvent {
        header: Header::now(""),
        kind,
        episode,
        episode_return,
        length,
    }
}
