//! The per-step arbitration logic, independent of DDS.
//!
//! [`Arbiter`] is fed what arrives (observations, novice and expert commands, the clock) and
//! returns, for each observed step, exactly one [`Outcome`]: the command for the robot, the
//! Decision explaining it, and the query to record when the expert labelled the state.
//!
//! Per step `(episode, step)`:
//! 1. The observation opens the step. Commands that came before their observation wait in a
//!    small buffer; commands for steps already decided are stale and dropped.
//! 2. The novice is waited for only when there is a model (with none, everything goes to the
//!    expert), at most `novice_timeout` after the observation. Its command is used only if it
//!    has the right length, finite numbers inside the bounds, and the version of the model that
//!    gates the step.
//! 3. The gate decides. If the novice acts and no label is wanted, the step is done at once.
//!    Otherwise the expert is waited for, at most `expert_timeout`; a valid expert command acts
//!    (and is a query when the gate says so); without one, the configured fallback (zero or
//!    hold) acts.
//! 4. A newer observation closes a step still open: what has not arrived by then is missing.
//!
//! With the expert on demand ([`ExpertMode::OnDemand`]) the expert computes nothing unasked: in
//! step 3, once the gate has decided that the step needs the expert (it acts, or its label is
//! wanted), the arbiter queues one [`ExpertAsk`] ([`Arbiter::take_asks`]) and waits for the
//! answer exactly as it waits for a streamed command. The gate's inputs do not depend on the
//! expert's command (only on whether a rejected one arrived), so the decisions are those of
//! stream mode whenever the expert answers. While the answer is pending past the step's
//! deadline (real time) the fallback acts, and a `hold` fallback then never re-sends a novice
//! command the gate has just overruled (zero instead).
//!
//! Nothing here blocks, sleeps or allocates per step beyond the messages it returns.

pub mod validate;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::core::gate::{Actor, Gate, GateDecision, Reason, StepInput};
use crate::core::model::Model;
use crate::msgs::{Command, Decision, Header, Observation, QueriedSample, Source, Time};
use validate::{check_action, check_novice, check_observation, Bounds, Invalid};

/// How episodes are paced (see DESIGN.md): in lockstep the simulator waits for the arbiter's
/// status after each episode end; in real time nothing waits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Lockstep,
    Realtime,
}

impl Mode {
    pub fn parse(s: &str) -> Option<Mode> {
        match s {
            "lockstep" => Some(Mode::Lockstep),
            "realtime" | "real_time" => Some(Mode::Realtime),
            _ => None,
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Lockstep => "lockstep",
            Mode::Realtime => "realtime",
        }
    }
}

/// What acts when neither the novice nor the expert may.
#[derive(Debug, Clone, PartialEq)]
pub enum Fallback {
    /// The zero action (moved into the bounds): zero torque for a torque-controlled arm.
    Zero,
    /// The last command sent in this episode (zero at its start).
    Hold,
    /// A configured command (the `safe_command` parameter), inside the bounds.
    Safe(Vec<f64>),
}

impl Fallback {
    /// `zero`, `hold`, or `safe_command` with the configured command.
    pub fn parse(s: &str, safe_command: &[f64]) -> Option<Fallback> {
        match s {
            "zero" => Some(Fallback::Zero),
            "hold" => Some(Fallback::Hold),
            "safe_command" => Some(Fallback::Safe(safe_command.to_vec())),
            _ => None,
        }
    }
    pub fn as_str(&self) -> &'static str {
        match self {
            Fallback::Zero => "zero",
            Fallback::Hold => "hold",
            Fallback::Safe(_) => "safe_command",
        }
    }
}

/// How the expert is asked (the `expert_mode` parameter).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ExpertMode {
    /// The expert computes a command for every observation; the arbiter uses what it needs.
    #[default]
    Stream,
    /// The arbiter asks the expert ([`ExpertAsk`]) only where the gate needs it.
    OnDemand,
}

impl ExpertMode {
    pub fn parse(s: &str) -> Option<ExpertMode> {
        match s {
            "stream" => Some(ExpertMode::Stream),
            "on_demand" | "on-demand" => Some(ExpertMode::OnDemand),
            _ => None,
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            ExpertMode::Stream => "stream",
            ExpertMode::OnDemand => "on_demand",
        }
    }
}

/// Why the expert is asked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AskReason {
    /// Its action goes to the robot (the gate sent the expert, or the state or the novice's
    /// command is unusable).
    Query,
    /// The novice acts; the expert's action is a training label only (DAgger).
    Label,
}

impl AskReason {
    /// The ExpertRequest message's `reason`.
    pub fn as_str(self) -> &'static str {
        match self {
            AskReason::Query => "query",
            AskReason::Label => "label",
        }
    }
}

/// One request to the expert (on demand): its action in the state of `(episode, step)`.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpertAsk {
    pub episode: u32,
    pub step: u32,
    /// The observation the step is gated on.
    pub state: Vec<f64>,
    pub reason: AskReason,
    /// The gate's decision inputs, for an allocator that ranks requests (issue 15): the upper
    /// confidence bound `mu + k sigma`, the bound `tau`, `sigma` (NaN where the gate made no
    /// estimate), `risk` (SafeDAgger's P(unsafe), else NaN) and `constraint` (the state itself
    /// is broken: NaN or outside its limits, or the safety classifier flags it).
    pub ucb: f64,
    pub tau: f64,
    pub sigma: f64,
    pub risk: f64,
    pub constraint: bool,
}

/// What a step the expert cannot take now (its request deferred by the allocator) gets (the
/// `deferred_action` parameter).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeferredAction {
    /// The fallback (the safe command).
    #[default]
    Safe,
    /// The novice's command if it is valid for the step, else the fallback.
    Novice,
}

impl DeferredAction {
    pub fn parse(s: &str) -> Option<DeferredAction> {
        match s {
            "safe" => Some(DeferredAction::Safe),
            "novice" => Some(DeferredAction::Novice),
            _ => None,
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            DeferredAction::Safe => "safe",
            DeferredAction::Novice => "novice",
        }
    }
}

/// The Decision reason of a step completed by a deferral.
pub const REASON_EXPERT_DEFERRED: &str = "expert_deferred";

/// The arbiter's settings.
#[derive(Debug, Clone)]
pub struct ArbiterConfig {
    pub obs_dim: usize,
    pub bounds: Bounds,
    pub novice_timeout: Duration,
    pub expert_timeout: Duration,
    pub fallback: Fallback,
    pub mode: Mode,
    /// Seed of the per-step keys (dropout masks, DAgger's coin).
    pub seed: u64,
    /// Commands kept while waiting for their observation, per source.
    pub early_buffer: usize,
    /// Real time: the latest a step is decided after its observation arrived (one control
    /// period less the transit back to the robot); waits for the novice and the expert end there
    /// too. `None` in lockstep, where the timeouts alone apply.
    pub step_deadline: Option<Duration>,
    /// Steps ahead of the last one an observation of the same episode may be: one further ahead
    /// is refused as implausible (a glitched step number).
    pub step_window: u32,
}

/// One observation's result, to be sent in this order: `command`, then (recorded and synced)
/// `query`, then `decision`. A refused observation has no command (its Decision's source is
/// REFUSED and its reason `obs_rejected_*`).
#[derive(Debug, Clone)]
pub struct Outcome {
    pub command: Option<Command>,
    pub decision: Decision,
    pub query: Option<QueriedSample>,
    /// Time from the observation's arrival to this outcome.
    pub latency: Duration,
    /// On demand: the expert was asked for this step (its answer came, or it was still
    /// pending when the step was decided).
    pub expert_asked: bool,
    /// When the observation arrived (the `now` of its [`Arbiter::on_observation`]).
    pub opened: Instant,
}

impl Outcome {
    pub fn source(&self) -> Option<Source> {
        Source::from_code(self.decision.source)
    }
}

/// Counts for the diagnostics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counters {
    pub steps: u64,
    pub novice: u64,
    pub expert: u64,
    pub fallback: u64,
    pub queries: u64,
    /// Decisions by reason.
    pub reasons: BTreeMap<String, u64>,
    /// Inputs rejected, by `source_problem` (e.g. `novice_nonfinite`, `observation_wrong_length`).
    pub rejected: BTreeMap<String, u64>,
    pub duplicate_observations: u64,
    pub out_of_order_observations: u64,
    /// Observations refused, all reasons (duplicates and out-of-order ones included).
    pub refused_observations: u64,
    /// Steps never observed: gaps in an episode's step numbers.
    pub skipped_steps: u64,
    pub stale_commands: u64,
    pub duplicate_commands: u64,
    pub early_commands_dropped: u64,
    /// Requests sent to the expert (on demand).
    pub expert_requests: u64,
    /// Steps completed by a deferral (no expert free): the robot waited on the safe command
    /// (or the novice, `deferred_action: novice`) instead of the expert it needed.
    pub idle_steps: u64,
    /// Deferrals of a label request: the novice acted as the gate decided, without a label.
    pub labels_deferred: u64,
    /// Deferrals for no step waiting on the expert (another step, or one decided already).
    pub deferrals_ignored: u64,
}

/// What one episode looked like, for the log line.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EpisodeStats {
    pub steps: u64,
    pub novice: u64,
    pub expert: u64,
    pub fallback: u64,
    pub queries: u64,
    /// Steps completed by a deferral ([`Counters::idle_steps`]).
    pub idle: u64,
}

impl EpisodeStats {
    /// Share of steps the expert (or the fallback) acted in.
    pub fn expert_share(&self) -> f64 {
        if self.steps == 0 {
            0.0
        } else {
            (self.expert + self.fallback) as f64 / self.steps as f64
        }
    }
}

type StepId = (u32, u32);

#[derive(Debug)]
enum Slot {
    Empty,
    Valid(Command),
    Rejected(Invalid),
}

impl Slot {
    fn resolved(&self) -> bool {
        !matches!(self, Slot::Empty)
    }
    fn valid(&self) -> Option<&Command> {
        match self {
            Slot::Valid(c) => Some(c),
            _ => None,
        }
    }
}

#[derive(Debug)]
struct Pending {
    id: StepId,
    obs: Observation,
    obs_problem: Option<Invalid>,
    opened: Instant,
    novice: Slot,
    expert: Slot,
    /// The gate's decision, made once the novice is resolved, with the model that made it.
    decided: Option<(GateDecision, u64)>,
    /// The gate was asked once whether the novice's command matters at all.
    probed: bool,
    /// The model gating this step: the one current when its observation arrived.
    model: Option<Arc<Model>>,
    /// On demand: the expert was asked for this step, and why.
    asked: bool,
    ask_reason: Option<AskReason>,
    /// The expert's request was deferred: the step completes without it.
    deferred: bool,
}

/// The per-step state machine. See the module docs.
pub struct Arbiter {
    cfg: ArbiterConfig,
    gate: Box<dyn Gate>,
    model: Option<Arc<Model>>,
    pending: Option<Pending>,
    early_novice: BTreeMap<StepId, Command>,
    early_expert: BTreeMap<StepId, Command>,
    last_done: Option<StepId>,
    last_command: Option<(u32, Vec<f64>)>,
    /// The last command sent was the novice's.
    last_was_novice: bool,
    expert_mode: ExpertMode,
    deferred_action: DeferredAction,
    /// Requests to the expert not yet handed out ([`Arbiter::take_asks`]).
    asks: Vec<ExpertAsk>,
    counters: Counters,
    episode: EpisodeStats,
    episode_id: Option<u32>,
    /// The episode of the last START event: its observations are expected.
    started: Option<u32>,
    /// The episode of the last END event.
    ended: Option<u32>,
}

/// Why an observation was refused (the Decision's reason is `obs_rejected_<this>`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// The step being decided, or the one just decided, again.
    Duplicate,
    /// A step of the current episode before the last one.
    Stale,
    /// More than `step_window` steps past the last one (a glitched step number).
    OutOfWindow,
    /// An episode that ended already.
    StaleEpisode,
    /// A later episode that has not started (no START event, and not the next one's first steps).
    UnknownEpisode,
}

impl Refusal {
    pub fn as_str(self) -> &'static str {
        match self {
            Refusal::Duplicate => "duplicate",
            Refusal::Stale => "stale",
            Refusal::OutOfWindow => "out_of_window",
            Refusal::StaleEpisode => "stale_episode",
            Refusal::UnknownEpisode => "unknown_episode",
        }
    }
}

impl Arbiter {
    pub fn new(cfg: ArbiterConfig, gate: Box<dyn Gate>) -> Arbiter {
        Arbiter {
            cfg,
            gate,
            model: None,
            pending: None,
            early_novice: BTreeMap::new(),
            early_expert: BTreeMap::new(),
            last_done: None,
            last_command: None,
            last_was_novice: false,
            expert_mode: ExpertMode::Stream,
            deferred_action: DeferredAction::Safe,
            asks: Vec::new(),
            counters: Counters::default(),
            episode: EpisodeStats::default(),
            episode_id: None,
            started: None,
            ended: None,
        }
    }

    pub fn config(&self) -> &ArbiterConfig {
        &self.cfg
    }

    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Streamed expert (the default) or asked on demand.
    pub fn set_expert_mode(&mut self, mode: ExpertMode) {
        self.expert_mode = mode;
    }

    pub fn expert_mode(&self) -> ExpertMode {
        self.expert_mode
    }

    /// What a deferred step gets ([`Arbiter::on_deferred`]).
    pub fn set_deferred_action(&mut self, a: DeferredAction) {
        self.deferred_action = a;
    }

    /// The expert's request for `(episode, step)` was deferred (no expert free, issue 15).
    /// When that is the step waiting on the expert, it completes at once: a query step with
    /// the fallback (or the valid novice command with [`DeferredAction::Novice`]), reason
    /// [`REASON_EXPERT_DEFERRED`], counted as idle; a label step as the gate decided (the
    /// novice), without the label. Any other deferral is ignored (counted), and an expert
    /// answer that comes after it is stale.
    pub fn on_deferred(&mut self, episode: u32, step: u32, now: Instant) -> Option<Outcome> {
        let waiting = self
            .pending
            .as_ref()
            .is_some_and(|p| p.id == (episode, step) && p.asked && !p.expert.resolved());
        if !waiting {
            self.counters.deferrals_ignored += 1;
            return None;
        }
        let p = self.pending.as_mut()?;
        p.deferred = true;
        let d = p.decided.as_ref().map(|(d, _)| *d);
        self.complete(now, d)
    }

    /// The requests to the expert queued since the last call (on demand), oldest first: each
    /// step is asked for at most once. The caller sends them before anything else it got from
    /// the same event.
    pub fn take_asks(&mut self) -> Vec<ExpertAsk> {
        std::mem::take(&mut self.asks)
    }

    pub fn gate_name(&self) -> &'static str {
        self.gate.name()
    }

    /// The model gating new steps (a step already being decided keeps the one it started with).
    pub fn set_model(&mut self, model: Option<Arc<Model>>) {
        self.model = model;
    }

    pub fn model(&self) -> Option<&Arc<Model>> {
        self.model.as_ref()
    }

    pub fn model_version(&self) -> u64 {
        self.model.as_ref().map_or(0, |m| m.version)
    }

    /// Replaces the gate (e.g. after tau or k changed at run time). The gate owns tau: decisions
    /// the gate did not make report [`Gate::tau`].
    pub fn set_gate(&mut self, gate: Box<dyn Gate>) {
        self.gate = gate;
    }

    /// The step being decided, if any.
    pub fn pending_step(&self) -> Option<(u32, u32)> {
        self.pending.as_ref().map(|p| p.id)
    }

    /// The waits for the novice and the expert: the timeouts, cut at the step deadline in
    /// real time.
    fn waits(&self) -> (Duration, Duration) {
        let cap = self.cfg.step_deadline.unwrap_or(Duration::MAX);
        (
            self.cfg.novice_timeout.min(cap),
            self.cfg.expert_timeout.min(cap),
        )
    }

    /// When [`poll`](Self::poll) next has something to do.
    pub fn next_deadline(&self) -> Option<Instant> {
        let p = self.pending.as_ref()?;
        let (novice_wait, expert_wait) = self.waits();
        let waits_novice = p.model.is_some() && p.obs_problem.is_none() && !p.novice.resolved();
        if waits_novice && p.decided.is_none() {
            Some(p.opened + novice_wait)
        } else {
            Some(p.opened + expert_wait)
        }
    }

    /// An episode starts: steps of it are accepted even if an earlier run went further (the
    /// simulator was restarted).
    pub fn start_episode(&mut self, episode: u32) -> Vec<Outcome> {
        let mut out = Vec::new();
        if let Some(p) = &self.pending {
            if p.id.0 != episode {
                out.extend(self.finish_pending(Instant::now(), true));
            }
        }
        if let Some((e, _)) = self.last_done {
            if e >= episode {
                self.last_done = None;
            }
        }
        self.early_novice.retain(|k, _| k.0 >= episode);
        self.early_expert.retain(|k, _| k.0 >= episode);
        self.started = Some(episode);
        out
    }

    /// An episode ended: closes its open step and returns its numbers.
    pub fn end_episode(&mut self, episode: u32, now: Instant) -> (Vec<Outcome>, EpisodeStats) {
        let mut out = Vec::new();
        self.ended = Some(episode);
        if self.pending.as_ref().is_some_and(|p| p.id.0 == episode) {
            out.extend(self.finish_pending(now, true));
        }
        let stats = if self.episode_id == Some(episode) {
            std::mem::take(&mut self.episode)
        } else {
            EpisodeStats::default()
        };
        (out, stats)
    }

    /// An observation arrived. Returns the outcomes it completes (the previous step if it was
    /// still open, and this step if it can be decided at once).
    pub fn on_observation(&mut self, obs: Observation, now: Instant) -> Vec<Outcome> {
        let id = (obs.episode, obs.step);
        let mut out = Vec::new();
        // The step being decided, else the last one decided.
        let last_seen = self.pending.as_ref().map(|p| p.id).or(self.last_done);
        if let Some(why) = self.refusal(id, last_seen) {
            out.push(self.refuse(&obs, why, now));
            return out;
        }
        // The last step seen of this episode: a gap after it is steps never observed.
        if let Some((e, s)) = last_seen {
            if e == id.0 && id.1 > s + 1 {
                self.counters.skipped_steps += u64::from(id.1 - s - 1);
            }
        }
        if self.pending.is_some() {
            // A newer step: the open one is due now.
            out.extend(self.finish_pending(now, true));
        }
        let obs_problem = check_observation(&obs, self.cfg.obs_dim).err();
        if let Some(p) = &obs_problem {
            *self
                .counters
                .rejected
                .entry(format!("observation_{}", p.as_str()))
                .or_default() += 1;
        }
        // Commands that came first; older ones can never be used.
        let novice = self.early_novice.remove(&id);
        let expert = self.early_expert.remove(&id);
        let stale_n = self.early_novice.range(..id).count() + self.early_expert.range(..id).count();
        self.counters.stale_commands += stale_n as u64;
        self.early_novice = self.early_novice.split_off(&id);
        self.early_expert = self.early_expert.split_off(&id);
        if self.episode_id != Some(id.0) {
            self.episode_id = Some(id.0);
            self.episode = EpisodeStats::default();
        }
        self.pending = Some(Pending {
            id,
            obs,
            obs_problem,
            opened: now,
            novice: Slot::Empty,
            expert: Slot::Empty,
            decided: None,
            probed: false,
            model: self.model.clone(),
            asked: false,
            ask_reason: None,
            deferred: false,
        });
        if let Some(c) = novice {
            self.fill_novice(c);
        }
        if let Some(c) = expert {
            self.fill_expert(c);
        }
        out.extend(self.try_finish(now));
        out
    }

    /// Whether (and why) an observation of step `id` is refused. The reference is the step being
    /// decided, else the last one decided: a step of its episode must come after it and within
    /// `step_window` steps of it. A later episode must have started (its START event came), or be
    /// the next one at one of its first `step_window` steps while the current one has ended (its
    /// END came; START and observation travel on different topics, so the START may come second)
    /// or was never announced by a START (a robot that does not send episode events). So a
    /// glitched episode number in the middle of an announced episode is refused. A refused
    /// observation changes nothing.
    fn refusal(&self, id: StepId, reference: Option<StepId>) -> Option<Refusal> {
        let window = self.cfg.step_window;
        let started = self.started == Some(id.0);
        let Some((e, s)) = reference else {
            // Nothing seen yet (or a START reset it): the start of an episode.
            return (!started && id.1 >= window).then_some(Refusal::OutOfWindow);
        };
        if id.0 == e {
            if id.1 == s {
                Some(Refusal::Duplicate)
            } else if id.1 < s {
                Some(Refusal::Stale)
            } else if id.1 - s > window {
                Some(Refusal::OutOfWindow)
            } else {
                None
            }
        } else if id.0 < e {
            Some(Refusal::StaleEpisode)
        } else if started
            || (id.0 == e.saturating_add(1)
                && id.1 < window
                && (self.ended == Some(e) || self.started != Some(e)))
        {
            None
        } else {
            Some(Refusal::UnknownEpisode)
        }
    }

    /// The Decision for a refused observation: no command, nothing else changes.
    fn refuse(&mut self, obs: &Observation, why: Refusal, now: Instant) -> Outcome {
        let c = &mut self.counters;
        c.refused_observations += 1;
        match why {
            Refusal::Duplicate => c.duplicate_observations += 1,
            Refusal::Stale | Refusal::StaleEpisode => c.out_of_order_observations += 1,
            Refusal::OutOfWindow | Refusal::UnknownEpisode => {}
        }
        let reason = format!("obs_rejected_{}", why.as_str());
        *c.reasons.entry(reason.clone()).or_default() += 1;
        Outcome {
            command: None,
            decision: Decision {
                header: Header {
                    stamp: Time::now(),
                    frame_id: obs.header.frame_id.clone(),
                },
                episode: obs.episode,
                step: obs.step,
                source: Source::Refused.code(),
                mu: f64::NAN,
                sigma: f64::NAN,
                ucb: f64::NAN,
                tau: self.gate.tau(),
                reason,
                query: false,
                model_version: self.model_version(),
            },
            query: None,
            latency: Duration::ZERO,
            expert_asked: false,
            opened: now,
        }
    }

    /// A novice command arrived.
    pub fn on_novice(&mut self, cmd: Command, now: Instant) -> Option<Outcome> {
        if !self.route(&cmd, true) {
            return None;
        }
        self.fill_novice(cmd);
        self.try_finish(now)
    }

    /// An expert command arrived.
    pub fn on_expert(&mut self, cmd: Command, now: Instant) -> Option<Outcome> {
        if !self.route(&cmd, false) {
            return None;
        }
        self.fill_expert(cmd);
        self.try_finish(now)
    }

    /// The clock moved: decides a step whose waits have run out.
    pub fn poll(&mut self, now: Instant) -> Option<Outcome> {
        self.try_finish(now)
    }

    /// Closes the open step now, whatever has arrived (shutdown).
    pub fn flush(&mut self, now: Instant) -> Option<Outcome> {
        self.finish_pending(now, true)
    }

    /// `true` when `cmd` is for the open step; otherwise buffers or drops it.
    fn route(&mut self, cmd: &Command, novice: bool) -> bool {
        let id = (cmd.episode, cmd.step);
        if let Some(p) = &self.pending {
            if p.id == id {
                return true;
            }
            if id < p.id {
                self.counters.stale_commands += 1;
                return false;
            }
        } else if self.last_done.is_some_and(|l| id <= l) {
            self.counters.stale_commands += 1;
            return false;
        }
        // For a step not observed yet.
        let cap = self.cfg.early_buffer;
        let buf = if novice {
            &mut self.early_novice
        } else {
            &mut self.early_expert
        };
        if buf.contains_key(&id) {
            self.counters.duplicate_commands += 1;
            return false;
        }
        buf.insert(id, cmd.clone());
        while buf.len() > cap {
            // Keep the oldest: they are the ones the next observations will want.
            buf.pop_last();
            self.counters.early_commands_dropped += 1;
        }
        false
    }

    fn gating_version(&self, p: &Pending) -> u64 {
        p.model.as_ref().map_or(0, |m| m.version)
    }

    fn fill_novice(&mut self, cmd: Command) {
        let Some(p) = self.pending.as_ref() else {
            return;
        };
        if p.novice.resolved() {
            self.counters.duplicate_commands += 1;
            return;
        }
        let version = self.gating_version(p);
        let slot = match check_novice(&cmd, &self.cfg.bounds, version) {
            Ok(()) => Slot::Valid(cmd),
            Err(e) => {
                *self
                    .counters
                    .rejected
                    .entry(format!("novice_{}", e.as_str()))
                    .or_default() += 1;
                Slot::Rejected(e)
            }
        };
        if let Some(p) = self.pending.as_mut() {
            p.novice = slot;
        }
    }

    fn fill_expert(&mut self, cmd: Command) {
        let Some(p) = self.pending.as_mut() else {
            return;
        };
        if p.expert.resolved() {
            self.counters.duplicate_commands += 1;
            return;
        }
        p.expert = match check_action(&cmd.data, &self.cfg.bounds) {
            Ok(()) => Slot::Valid(cmd),
            Err(e) => {
                *self
                    .counters
                    .rejected
                    .entry(format!("expert_{}", e.as_str()))
                    .or_default() += 1;
                Slot::Rejected(e)
            }
        };
    }

    fn try_finish(&mut self, now: Instant) -> Option<Outcome> {
        self.finish_pending(now, false)
    }

    /// Decides the open step if it can be (or must be, with `force`).
    fn finish_pending(&mut self, now: Instant, force: bool) -> Option<Outcome> {
        let (novice_wait, expert_wait) = self.waits();
        let p = self.pending.as_mut()?;
        let novice_expired = force || now >= p.opened + novice_wait;
        let expert_expired = force || now >= p.opened + expert_wait;
        let expert_done = p.expert.resolved() || expert_expired;

        if p.obs_problem.is_some() {
            // No gate on a broken state: the expert if valid, else the fallback.
            if !expert_done {
                self.ask(AskReason::Query);
                return None;
            }
            return self.complete(now, None);
        }

        if p.decided.is_none() {
            let model = p.model.as_deref();
            let version = model.map_or(0, |m| m.version);
            let expert_available = !p.expert.resolved() || p.expert.valid().is_some();
            let novice_done = p.novice.resolved() || model.is_none() || novice_expired;
            if !novice_done && !p.probed {
                // Would the novice's command matter? (BAgger with UCB above tau: no.) Then the
                // step need not wait for it.
                p.probed = true;
                let probe = self.gate.decide(
                    model,
                    &StepInput {
                        episode: p.id.0,
                        step: p.id.1,
                        state: &p.obs.data,
                        novice: None,
                        expert_available,
                    },
                );
                if probe.reason != Reason::NoviceMissing {
                    p.decided = Some((probe, version));
                }
            }
            if p.decided.is_none() {
                if !novice_done {
                    return None;
                }
                let input = StepInput {
                    episode: p.id.0,
                    step: p.id.1,
                    state: &p.obs.data,
                    novice: p.novice.valid().map(|c| c.data.as_slice()),
                    expert_available,
                };
                let d = self.gate.decide(model, &input);
                p.decided = Some((d, version));
            }
        }
        let (d, _) = p.decided.as_ref()?;
        let novice_acts = d.actor == Actor::Novice && p.novice.valid().is_some();
        let needs_expert = !novice_acts || d.query;
        if needs_expert && !expert_done {
            self.ask(if novice_acts {
                AskReason::Label
            } else {
                AskReason::Query
            });
            return None;
        }
        let d = *d;
        self.complete(now, Some(d))
    }

    /// On demand: asks the expert for the open step, once.
    fn ask(&mut self, reason: AskReason) {
        if self.expert_mode != ExpertMode::OnDemand {
            return;
        }
        let Some(p) = self.pending.as_mut() else {
            return;
        };
        if p.asked || p.expert.resolved() {
            return;
        }
        p.asked = true;
        p.ask_reason = Some(reason);
        self.counters.expert_requests += 1;
        let d = p.decided.as_ref().map(|(d, _)| d);
        let tau = d.map_or_else(|| self.gate.tau(), |d| d.tau);
        let nan = f64::NAN;
        let (ucb, sigma) = d.map_or((nan, nan), |d| (d.ucb, d.sigma));
        // SafeDAgger reports P(unsafe) as mu; no other gate estimates a risk.
        let risk = match d {
            Some(d) if self.gate.name() == "safe_dagger" => d.mu,
            _ => nan,
        };
        let constraint =
            p.obs_problem.is_some() || d.is_some_and(|d| d.reason == Reason::SafetyUnsafe);
        self.asks.push(ExpertAsk {
            episode: p.id.0,
            step: p.id.1,
            state: p.obs.data.clone(),
            reason,
            ucb,
            tau,
            sigma,
            risk,
            constraint,
        });
    }

    /// Builds the outcome of the open step and closes it.
    fn complete(&mut self, now: Instant, d: Option<GateDecision>) -> Option<Outcome> {
        let p = self.pending.take()?;
        let version = p.decided.as_ref().map_or(0, |(_, v)| *v);
        let expert = p.expert.valid();
        let novice = p.novice.valid();
        let tau = d.as_ref().map_or_else(|| self.gate.tau(), |d| d.tau);
        let (mu, sigma, ucb) = d
            .as_ref()
            .map_or((f64::NAN, f64::NAN, f64::NAN), |d| (d.mu, d.sigma, d.ucb));

        // An expert asked and still pending never gets a novice command held in its place
        // (the gate has just overruled the novice, or wants the expert's label).
        let no_novice_hold = p.asked && self.last_was_novice;
        let fallback_data = match &self.cfg.fallback {
            Fallback::Zero => self.cfg.bounds.zero(),
            Fallback::Safe(c) => c.clone(),
            Fallback::Hold => match &self.last_command {
                Some((e, c)) if *e == p.id.0 && !no_novice_hold => c.clone(),
                _ => self.cfg.bounds.zero(),
            },
        };
        let deferred_query = p.deferred && p.ask_reason != Some(AskReason::Label);

        // Who acts, with which numbers, why, and whether the expert's label is a query.
        let (source, data, reason, query) = match (&d, novice, expert) {
            // No expert free for a step that needed it (issue 15): the robot waits.
            _ if deferred_query => {
                let reason = REASON_EXPERT_DEFERRED.to_owned();
                match novice {
                    Some(n)
                        if self.deferred_action == DeferredAction::Novice
                            && p.obs_problem.is_none() =>
                    {
                        (Source::Novice, n.data.clone(), reason, false)
                    }
                    _ => (Source::Fallback, fallback_data, reason, false),
                }
            }
            (Some(d), Some(n), _) if d.actor == Actor::Novice => {
                let q = d.query && expert.is_some();
                (
                    Source::Novice,
                    n.data.clone(),
                    d.reason.as_str().to_owned(),
                    q,
                )
            }
            (_, _, Some(e)) => {
                let reason = match (&d, &p.obs_problem) {
                    (_, Some(prob)) => format!("observation_{}", prob.as_str()),
                    // The gate would have let the novice act; its command was unusable.
                    (Some(d), None) if d.reason == Reason::NoviceMissing => match &p.novice {
                        Slot::Rejected(prob) => format!("novice_{}", prob.as_str()),
                        _ => d.reason.as_str().to_owned(),
                    },
                    (Some(d), None) => d.reason.as_str().to_owned(),
                    (None, None) => "no_decision".to_owned(),
                };
                let q = p.obs_problem.is_none() && d.as_ref().is_some_and(|d| d.query);
                (Source::Expert, e.data.clone(), reason, q)
            }
            (_, _, None) => {
                let why = match &p.expert {
                    Slot::Rejected(prob) => format!("expert_{}", prob.as_str()),
                    _ => "expert_missing".to_owned(),
                };
                (Source::Fallback, fallback_data, why, false)
            }
        };

        let stamp = Time::now();
        let header = Header {
            stamp,
            frame_id: p.obs.header.frame_id.clone(),
        };
        let command = Command {
            header: header.clone(),
            episode: p.id.0,
            step: p.id.1,
            model_version: if source == Source::Novice { version } else { 0 },
            data,
        };
        let query = (query && expert.is_some()).then(|| QueriedSample {
            header: header.clone(),
            episode: p.id.0,
            step: p.id.1,
            model_version: version,
            observation: p.obs.data.clone(),
            expert_action: expert.map(|e| e.data.clone()).unwrap_or_default(),
            novice_action: novice.map(|n| n.data.clone()).unwrap_or_default(),
            mu,
            sigma,
        });
        let decision = Decision {
            header,
            episode: p.id.0,
            step: p.id.1,
            source: source.code(),
            mu,
            sigma,
            ucb,
            tau,
            reason,
            query: query.is_some(),
            model_version: version,
        };

        // Counters.
        let c = &mut self.counters;
        c.steps += 1;
        self.episode.steps += 1;
        match source {
            Source::Novice => {
                c.novice += 1;
                self.episode.novice += 1;
            }
            Source::Expert => {
                c.expert += 1;
                self.episode.expert += 1;
            }
            Source::Fallback | Source::Refused => {
                c.fallback += 1;
                self.episode.fallback += 1;
            }
        }
        if query.is_some() {
            c.queries += 1;
            self.episode.queries += 1;
        }
        if deferred_query {
            c.idle_steps += 1;
            self.episode.idle += 1;
        } else if p.deferred {
            c.labels_deferred += 1;
        }
        *c.reasons.entry(decision.reason.clone()).or_default() += 1;
        self.last_done = Some(p.id);
        self.last_command = Some((p.id.0, command.data.clone()));
        self.last_was_novice = source == Source::Novice;

        Some(Outcome {
            command: Some(command),
            decision,
            query,
            latency: now.saturating_duration_since(p.opened),
            expert_asked: p.asked,
            opened: p.opened,
        })
    }
}

#[cfg(test)]
mod tests;
