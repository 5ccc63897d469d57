//! `bagger arbiter` as a type: the node's whole behaviour, one method per event, without DDS.
//!
//! [`ArbiterNode`] owns the per-step state machine ([`Arbiter`]), the training set D, the
//! recorder and the retraining bookkeeping. The DDS wrapper ([`super::arbiter_dds`]) turns each
//! subscription, timer and channel into one call here and hands every output to [`Outputs`]; a
//! test does the same with synthetic events and a recording [`Outputs`] (see
//! `tests/arbiter_node.rs`), as dora-rs tests its nodes.
//!
//! Events: [`on_observation`](ArbiterNode::on_observation), [`on_novice`](ArbiterNode::on_novice),
//! [`on_expert`](ArbiterNode::on_expert), [`on_episode`](ArbiterNode::on_episode) (START / END),
//! [`on_trained`](ArbiterNode::on_trained) (a finished retrain),
//! [`on_parameter`](ArbiterNode::on_parameter) (a run-time set, already validated),
//! [`on_deadline`](ArbiterNode::on_deadline) (a step's wait ran out, see
//! [`next_deadline`](ArbiterNode::next_deadline)), [`on_tick`](ArbiterNode::on_tick) (1 Hz:
//! diagnostics, recorder retry), [`on_malformed`](ArbiterNode::on_malformed) and
//! [`shutdown`](ArbiterNode::shutdown).
//!
//! Invariants kept here (and tested in `tests/arbiter_node.rs`):
//! - every observation gets exactly one Decision; every accepted step exactly one command, sent
//!   before its Decision;
//! - acknowledged means durable: a Decision says `query = true` only when the recorder returned
//!   that the sample is fsynced; a label that could not be recorded is not a query and is not
//!   added to D (so D and the bag agree after a restart), and it is counted
//!   (`labels_unrecorded` in the status and the diagnostics). Without a recording directory
//!   nothing is durable and every label is a query;
//! - a resumed node announces the last episode of the recording, so a simulator continues after
//!   it (no `(episode, step)` recorded twice);
//! - retraining runs off the event loop ([`Outputs::train`]); its model is swapped in between
//!   two events, never half-trained.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use ros2_client::ParameterValue;

use super::arbiter_params::Settings;
use super::diagnostics::{self, RecordingState, Snapshot};
use super::recorder::{Recorder, RecorderTopics};
use super::step_timing::StepTiming;
use super::RosError;
use crate::arbiter::{Arbiter, Counters, EpisodeStats, Mode, Outcome};
use crate::core::dataset::Dataset;
use crate::core::gate::{build_gate, GateConfig, GateKind};
use crate::core::kmode::{self, KChoice, KMode};
use crate::core::learner::Learner;
use crate::core::model::Model;
use crate::fleet::client::FleetClient;
use crate::msgs::{
    ArbiterStatus, Command, Decision, DiagnosticArray, EpisodeEvent, ExpertDeferral, ExpertRequest,
    FleetAck, FleetModel, FleetProgress, FleetQuery, Handover, Header, Observation, PolicyUpdate,
    Source,
};
use crate::record::Resume;

pub use super::arbiter_dds::{run_arbiter, ArbiterOptions};

/// Default node name.
pub const NODE_NAME: &str = "bagger_arbiter";

/// Where the node's outputs go: DDS publishers and the blocking pool in the node, vectors in a
/// test. Calls come in the order they must be sent.
pub trait Outputs {
    /// The command the robot applies (before the Decision that explains it).
    fn command(&mut self, c: Command);
    fn decision(&mut self, d: Decision);
    /// The latched `arbiter/status`.
    fn status(&mut self, s: ArbiterStatus);
    /// The latched `novice/policy`.
    fn policy(&mut self, p: PolicyUpdate);
    fn diagnostics(&mut self, d: DiagnosticArray);
    /// Runs `job` off the event loop; its result goes to [`ArbiterNode::on_trained`].
    fn train(&mut self, job: TrainJob);
    /// `expert/request` (expert_mode on_demand): the expert is asked for one step.
    fn expert_request(&mut self, r: ExpertRequest);
    /// The latched `arbiter/handover`: who is in control changed.
    fn handover(&mut self, h: Handover);
    /// `/fleet/queries` (learner fleet): a durable query, or one sent again.
    fn fleet_query(&mut self, q: FleetQuery);
    /// `/fleet/progress` (learner fleet): an episode END processed.
    fn fleet_progress(&mut self, p: FleetProgress);
}

/// One retrain, self-contained: [`TrainJob::run`] is a pure, blocking function of it.
pub struct TrainJob {
    learner: Arc<Learner>,
    data: Dataset,
    version: u64,
    seed: u64,
    k_mode: KMode,
}

impl TrainJob {
    /// A retrain of `learner` on `data` into model `version` (the arbiter's, and the fleet
    /// learner's: `src/fleet`); `seed` is the run's seed.
    pub fn new(
        learner: Arc<Learner>,
        data: Dataset,
        version: u64,
        seed: u64,
        k_mode: KMode,
    ) -> TrainJob {
        TrainJob {
            learner,
            data,
            version,
            seed,
            k_mode,
        }
    }

    /// The model version it trains.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Trains (blocking: seconds for a GP on a large D) and times it.
    pub fn run(self) -> TrainResult {
        let t0 = Instant::now();
        let train_seed = crate::core::rng::derive(self.seed, self.version);
        let result = kmode::train(
            &self.learner,
            &self.data,
            self.version,
            train_seed,
            self.seed,
            self.k_mode,
        )
        .map_err(|e| e.to_string());
        TrainResult {
            result,
            took: t0.elapsed(),
            data_len: self.data.len(),
        }
    }

    /// The samples it trains on.
    pub fn data_len(&self) -> usize {
        self.data.len()
    }
}

/// What a retrain gave.
pub struct TrainResult {
    result: Result<(Model, KChoice), String>,
    took: Duration,
    data_len: usize,
}

impl TrainResult {
    /// The model and its k, or why training failed.
    pub fn into_result(self) -> Result<(Model, KChoice), String> {
        self.result
    }
    /// How long it trained.
    pub fn took(&self) -> Duration {
        self.took
    }
    /// The samples it trained on.
    pub fn data_len(&self) -> usize {
        self.data_len
    }
}

/// What the node starts from, besides its settings.
pub struct NodeInit {
    pub settings: Settings,
    /// The node's fully qualified name (for the diagnostics).
    pub fqn: String,
    /// Resolved topic names for the recording.
    pub topics: RecorderTopics,
    /// Where to record (none: nothing is recorded, nothing is durable).
    pub record_dir: Option<PathBuf>,
    /// The recording to carry on (D and the episode count come from it).
    pub resume: Option<Resume>,
    /// A model to gate with from the start.
    pub model: Option<Model>,
}

struct EpisodeLog {
    episode: u32,
    episode_return: Option<f64>,
    stats: EpisodeStats,
    unrecorded: u64,
}

/// The arbiter node without DDS. See the module docs.
pub struct ArbiterNode {
    settings: Settings,
    fqn: String,
    arb: Arbiter,
    data: Dataset,
    rec: Recorder,
    learner: Arc<Learner>,
    gate_cfg: GateConfig,
    /// The `k` parameter; in calibrated mode the gate uses the calibrated k once there is one.
    fixed_k: f64,
    k_calibrated: bool,
    k_source: String,
    training: bool,
    train_again: bool,
    next_version: u64,
    waiting_logs: Vec<EpisodeLog>,
    last_episode_processed: i64,
    last_retrain_s: f64,
    /// Acknowledged (durable) queries, the resumed ones included.
    queries_total: u64,
    /// The recorder's lost-label count when the current episode began (its END logs the rest).
    lost_before_episode: u64,
    last_source: Option<Source>,
    last_obs: Option<Instant>,
    last_novice: Option<Instant>,
    last_expert: Option<Instant>,
    malformed: u64,
    last_latency: Option<Duration>,
    max_latency: Duration,
    prev_counters: Counters,
    prev_unrecorded: u64,
    /// Who was in control in the last Handover sent.
    in_control: Option<u8>,
    /// Observation received -> command handed to [`Outputs::command`], per step.
    step_timing: StepTiming,
    /// The event that completed the step (its last input, or its deadline) -> command handed
    /// out: the arbiter's own work, without the wait for its inputs.
    step_work: StepTiming,
    /// The in-process novice's buffer (`novice: in_process`).
    novice_scratch: Vec<f64>,
    /// Standard io's lock: while set, every command goes out as this one (see [`Self::set_lock`]).
    lock_command: Option<Vec<f64>>,
    /// The robot's name in a fleet (the `robot_name` parameter or its default).
    robot: String,
    /// `learner: fleet`: the fleet's learner trains; see [`crate::fleet::client`].
    fleet: Option<FleetClient>,
}

impl ArbiterNode {
    /// Builds the node: D from the resumed recording, the recorder, the gate, the model.
    pub fn new(init: NodeInit) -> Result<ArbiterNode, RosError> {
        let NodeInit {
            settings,
            fqn,
            topics,
            record_dir,
            resume,
            model,
        } = init;
        let obs_dim = settings.arbiter.obs_dim;
        let act_dim = settings.arbiter.bounds.dim();
        let mut data = Dataset::new(obs_dim, act_dim);
        let mut next_version: u64 = 1;
        let mut prior_files = Vec::new();
        let mut last_episode_processed: i64 = -1;
        let fleet = settings.fleet.enabled.then(|| {
            let name = match settings.fleet.robot_name.as_str() {
                "" => crate::fleet::client::robot_name_of(&fqn),
                n => n.to_owned(),
            };
            let resumed = resume.as_ref().map_or(&[][..], |r| &r.queries[..]);
            FleetClient::new(
                name,
                settings.fleet.timeout,
                settings.arbiter.mode == Mode::Lockstep,
                obs_dim,
                act_dim,
                resumed,
            )
        });
        if let Some(r) = resume {
            let mut skipped = 0usize;
            for q in &r.queries {
                next_version = next_version.max(q.model_version + 1);
                if data.push(&q.observation, &q.expert_action).is_err() {
                    skipped += 1;
                }
            }
            if let Some(e) = r.last_episode {
                last_episode_processed = i64::from(e);
            }
            log::info!(
                "resumed {} queries, last episode {}: {r}{}",
                data.len(),
                last_episode_processed,
                if skipped > 0 {
                    format!("; {skipped} of the wrong size skipped")
                } else {
                    String::new()
                },
            );
            prior_files = r.files;
        }
        let mut rec = Recorder::new(topics, settings.record_decisions, settings.record_inputs);
        if let Some(dir) = &record_dir {
            rec.open(dir, prior_files);
        }
        let gate = build_gate(&settings.gate).map_err(|e| RosError::Config(e.to_string()))?;
        let mut arb = Arbiter::new(settings.arbiter.clone(), gate);
        arb.set_expert_mode(settings.expert_mode);
        arb.set_deferred_action(settings.deferred_action);
        // The robot's name in a fleet (ExpertRequest.robot), resolved here once.
        let robot = super::arbiter_params::robot_name(&settings.robot_name, &fqn);
        if let Some(m) = model {
            if m.obs_dim() != obs_dim || m.act_dim() != act_dim {
                return Err(RosError::Model(format!(
                    "model {} is {}->{}, the parameters say {obs_dim}->{act_dim}",
                    m.version,
                    m.obs_dim(),
                    m.act_dim()
                )));
            }
            next_version = next_version.max(m.version + 1);
            arb.set_model(Some(Arc::new(m)));
        }
        Ok(ArbiterNode {
            learner: Arc::new(Learner::new(settings.learner.clone())),
            gate_cfg: settings.gate.clone(),
            fixed_k: settings.k,
            k_calibrated: false,
            k_source: "parameter".to_owned(),
            training: false,
            train_again: false,
            next_version,
            waiting_logs: Vec::new(),
            last_episode_processed,
            last_retrain_s: 0.0,
            queries_total: data.len() as u64,
            lost_before_episode: 0,
            last_source: None,
            last_obs: None,
            last_novice: None,
            last_expert: None,
            malformed: 0,
            last_latency: None,
            max_latency: Duration::ZERO,
            prev_counters: Counters::default(),
            prev_unrecorded: 0,
            in_control: None,
            step_timing: StepTiming::new(),
            step_work: StepTiming::new(),
            novice_scratch: Vec::new(),
            lock_command: None,
            robot,
            fleet,
            settings,
            fqn,
            arb,
            data,
            rec,
        })
    }

    /// Before the first status: hands out the starting model, and retrains on resumed queries
    /// when there is no model yet.
    pub fn start(&mut self, out: &mut dyn Outputs) {
        if let Some(m) = self.arb.model().cloned() {
            publish_policy(out, &m);
        }
        if self.data.len() >= self.min_samples()
            && self.arb.model().is_none()
            && self.fleet.is_none()
        {
            log::info!("training on the {} resumed queries", self.data.len());
            self.start_training(out);
        }
    }

    /// Publishes the latched status (the lockstep simulator starts on it).
    pub fn announce(&mut self, out: &mut dyn Outputs) {
        out.status(self.status());
    }

    pub fn on_observation(&mut self, o: Observation, now: Instant, out: &mut dyn Outputs) {
        self.last_obs = Some(now);
        self.rec.observation(&o);
        let novice = match (self.settings.novice_in_process, self.arb.model()) {
            (true, Some(m)) => {
                super::in_process_novice::novice_command(m, &o, &mut self.novice_scratch)
            }
            _ => None,
        };
        // The in-process novice's command goes in first, as one that came before its
        // observation: the observation finds it, and the gate decides once (after it, a probe
        // without the novice and then the decision with it were two M-pass predictions).
        if let Some(c) = novice {
            self.last_novice = Some(now);
            self.rec.novice(&c);
            let outs = self.arb.on_novice(c, now);
            self.emit_all(outs, out);
        }
        let outs = self.arb.on_observation(o, now);
        self.emit_all(outs, out);
    }

    pub fn on_novice(&mut self, c: Command, now: Instant, out: &mut dyn Outputs) {
        self.last_novice = Some(now);
        self.rec.novice(&c);
        let outs = self.arb.on_novice(c, now);
        self.emit_all(outs, out);
    }

    pub fn on_expert(&mut self, c: Command, now: Instant, out: &mut dyn Outputs) {
        self.last_expert = Some(now);
        self.rec.expert(&c);
        let outs = self.arb.on_expert(c, now);
        self.emit_all(outs, out);
    }

    /// The fleet's allocator deferred the expert request of a step (no expert free, issue 15):
    /// the step waiting on it completes now (see [`Arbiter::on_deferred`]); one for any other
    /// step is ignored.
    pub fn on_expert_deferred(&mut self, d: ExpertDeferral, now: Instant, out: &mut dyn Outputs) {
        let outs = self.arb.on_deferred(d.episode, d.step, now);
        self.emit_all(outs, out);
    }

    /// The robot's name in a fleet (ExpertRequest.robot).
    pub fn robot_name(&self) -> &str {
        &self.robot
    }

    /// A message that could not be decoded (`what`: which input).
    /// `error` is formatted only for the lines that are logged.
    pub fn on_malformed(&mut self, what: &str, error: &dyn std::fmt::Debug) {
        self.malformed += 1;
        // One line per 100 (a flood of broken messages must not flood the log).
        if self.malformed % 100 == 1 {
            log::warn!(
                "unreadable {what} ({} malformed so far): {error:?}",
                self.malformed
            );
        }
    }

    /// The clock reached [`next_deadline`](Self::next_deadline).
    pub fn on_deadline(&mut self, now: Instant, out: &mut dyn Outputs) {
        let outs = self.arb.poll(now);
        self.emit_all(outs, out);
    }

    /// When the step being decided next needs [`on_deadline`](Self::on_deadline).
    pub fn next_deadline(&self) -> Option<Instant> {
        self.arb.next_deadline()
    }

    /// An episode START or END.
    pub fn on_episode(&mut self, ev: EpisodeEvent, now: Instant, out: &mut dyn Outputs) {
        match ev.kind {
            EpisodeEvent::START => {
                self.fleet_boundary(out);
                let outs = self.arb.start_episode(ev.episode);
                self.emit_all(outs, out);
                self.rec.episode(&ev);
            }
            EpisodeEvent::END => self.end_episode(ev, now, out),
            other => self.on_malformed("episode event", &format_args!("unknown kind {other}")),
        }
    }

    fn end_episode(&mut self, ev: EpisodeEvent, now: Instant, out: &mut dyn Outputs) {
        let (outs, stats) = self.arb.end_episode(ev.episode, now);
        self.emit_all(outs, out);
        // The END on disk (and everything before it) before the episode counts as processed.
        self.rec.episode(&ev);
        self.rec.checkpoint();
        self.waiting_logs.push(EpisodeLog {
            episode: ev.episode,
            episode_return: Some(ev.episode_return),
            stats,
            unrecorded: self.rec.lost() - self.lost_before_episode,
        });
        self.lost_before_episode = self.rec.lost();
        if self.fleet.is_some() {
            self.fleet_end_episode(&ev, &stats, now, out);
            return;
        }
        let processed = i64::from(ev.episode);
        let nothing_to_learn = self.data.len() < self.min_samples()
            || (self.settings.gate.gate == GateKind::ExpertOnly
                && !self.settings.gate.expert_label);
        if nothing_to_learn {
            self.last_episode_processed = self.last_episode_processed.max(processed);
            self.flush_logs(None);
            out.status(self.status());
            return;
        }
        if self.settings.arbiter.mode == Mode::Realtime {
            self.last_episode_processed = self.last_episode_processed.max(processed);
            out.status(self.status());
        }
        if self.training {
            self.train_again = true;
        } else {
            self.start_training(out);
        }
    }

    /// A retrain finished: swap its model in (with its k), announce it.
    pub fn on_trained(&mut self, t: TrainResult, out: &mut dyn Outputs) {
        self.training = false;
        self.last_retrain_s = t.took.as_secs_f64();
        match t.result {
            Ok((m, choice)) => {
                log::debug!(
                    "model {} trained on {} samples in {:.3} s",
                    m.version,
                    t.data_len,
                    self.last_retrain_s
                );
                self.next_version = m.version + 1;
                self.adopt_k(&m, &choice);
                publish_policy(out, &m);
                self.arb.set_model(Some(Arc::new(m)));
            }
            Err(e) => log::error!(
                "retraining on {} samples failed: {e}; keeping model {}",
                t.data_len,
                self.arb.model_version()
            ),
        }
        if let Some(last) = self.waiting_logs.iter().map(|l| i64::from(l.episode)).max() {
            self.last_episode_processed = self.last_episode_processed.max(last);
        }
        self.flush_logs(Some(t.took));
        if self.train_again {
            self.train_again = false;
            self.start_training(out);
        }
        if !self.training || self.settings.arbiter.mode == Mode::Realtime {
            out.status(self.status());
        }
    }

    /// The k that gates with model `m`, swapped in with it.
    fn adopt_k(&mut self, m: &Model, choice: &KChoice) {
        let k_new = choice.k(self.fixed_k);
        self.k_source = match choice {
            KChoice::Fixed => "parameter".to_owned(),
            KChoice::Calibrated { calibration: c, .. } => format!(
                "calibrated for model {}: target miss rate {}, {} held-out residuals (rank {}), raw k {:.4}",
                m.version, c.alpha, c.n, c.rank, c.k
            ),
            KChoice::NotCalibrated { why, held_out } => {
                log::warn!(
                    "k not calibrated for model {} ({held_out} samples held out): {why}; k = {}",
                    m.version,
                    self.fixed_k
                );
                format!("parameter (not calibrated: {why})")
            }
        };
        self.k_calibrated = matches!(choice, KChoice::Calibrated { .. });
        if k_new != self.gate_cfg.k {
            let mut g = self.gate_cfg.clone();
            g.k = k_new;
            match build_gate(&g) {
                Ok(gate) => {
                    log::info!("k = {k_new:.4} ({})", self.k_source);
                    self.arb.set_gate(gate);
                    self.gate_cfg = g;
                }
                Err(e) => log::error!(
                    "k = {k_new} refused by the gate: {e}; keeping k = {}",
                    self.gate_cfg.k
                ),
            }
        }
    }

    /// A parameter was set at run time (already checked by the parameter validator).
    pub fn on_parameter(&mut self, name: &str, v: &ParameterValue) {
        let mut g = self.gate_cfg.clone();
        match (name, v) {
            ("tau", ParameterValue::Double(x)) => g.tau = *x,
            ("k", ParameterValue::Double(x)) => {
                self.fixed_k = *x;
                if self.k_calibrated {
                    log::info!(
                        "k = {x}: the fixed k; the calibrated k {} stays in use until a retrain",
                        self.gate_cfg.k
                    );
                    return;
                }
                g.k = *x;
            }
            _ => return, // declarations at start-up: nothing changes
        }
        if g == self.gate_cfg {
            return;
        }
        match build_gate(&g) {
            Ok(gate) => {
                log::info!("{name} = {v:?}: gate rebuilt");
                self.arb.set_gate(gate);
                self.gate_cfg = g;
            }
            Err(e) => log::error!("{name} = {v:?} refused by the gate: {e}"),
        }
    }

    /// Once a second: the diagnostics; a failed recording tries to come back.
    pub fn on_tick(&mut self, now: Instant, out: &mut dyn Outputs) {
        self.rec.retry(now);
        self.fleet_tick(now, out);
        let rec_state = self.rec.state.clone();
        let snap = Snapshot {
            node_fqn: &self.fqn,
            counters: self.arb.counters(),
            previous: &self.prev_counters,
            last_source: self.last_source,
            model_version: self.arb.model_version(),
            dataset_size: self.data.len(),
            retraining: self.training,
            gate: self.arb.gate_name(),
            tau: self.gate_cfg.tau,
            k: self.gate_cfg.k,
            k_mode: self.settings.k_mode.as_str(),
            k_source: &self.k_source,
            observation_age: self.last_obs.map(|t| now - t),
            novice_age: self.last_novice.map(|t| now - t),
            expert_age: self.last_expert.map(|t| now - t),
            malformed_messages: self.malformed,
            recording: &rec_state,
            labels_unrecorded: self.rec.lost(),
            previous_labels_unrecorded: self.prev_unrecorded,
            last_latency: self.last_latency,
            max_latency: (self.max_latency > Duration::ZERO).then_some(self.max_latency),
            step_times: self.step_timing.summary(),
            step_work: self.step_work.summary(),
        };
        out.diagnostics(diagnostics::build(&snap));
        self.prev_counters = self.arb.counters().clone();
        self.prev_unrecorded = self.rec.lost();
    }

    /// Decides the open step with what has arrived, closes the recording.
    pub fn shutdown(&mut self, now: Instant, out: &mut dyn Outputs) {
        let outs = self.arb.flush(now);
        self.emit_all(outs, out);
        self.rec.close();
        log::info!(
            "stopped after {} steps, {} queries ({} labels could not be recorded)",
            self.arb.counters().steps,
            self.queries_total,
            self.rec.lost()
        );
    }

    // ---- standard io hooks (src/ros/standard_node.rs drives them) ----

    /// Decides the open step now with what has arrived (a timer tick: no waiting).
    pub fn decide_now(&mut self, now: Instant, out: &mut dyn Outputs) {
        let outs = self.arb.flush(now);
        self.emit_all(outs, out);
    }

    /// The lock (standard io): while `Some`, every step's command goes out as that command
    /// and its Decision says FALLBACK, reason `locked`; the gate still decides and a label is
    /// still recorded.
    pub fn set_lock(&mut self, command: Option<Vec<f64>>) {
        self.lock_command = command;
    }

    /// The command sent without a valid one: `safe_command`, else zero (in the bounds).
    pub fn safe_command(&self) -> Vec<f64> {
        match &self.settings.arbiter.fallback {
            crate::arbiter::Fallback::Safe(c) => c.clone(),
            _ => self.settings.arbiter.bounds.zero(),
        }
    }

    /// Whether the lock holds (the last [`Self::set_lock`]).
    pub fn lock_active(&self) -> bool {
        self.lock_command.is_some()
    }

    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    // ---- views (for the wrapper's log lines and for tests) ----

    pub fn arbiter(&self) -> &Arbiter {
        &self.arb
    }
    pub fn dataset(&self) -> &Dataset {
        &self.data
    }
    pub fn queries_total(&self) -> u64 {
        self.queries_total
    }
    /// Labels the gate wanted that could not be recorded: the recorder's count (it is asked
    /// for every label while a recording directory is configured).
    pub fn labels_unrecorded(&self) -> u64 {
        self.rec.lost()
    }
    pub fn recording(&self) -> &RecordingState {
        &self.rec.state
    }
    pub fn last_episode_processed(&self) -> i64 {
        self.last_episode_processed
    }
    pub fn gate_config(&self) -> &GateConfig {
        &self.gate_cfg
    }
    pub fn training(&self) -> bool {
        self.training
    }
    /// Observation received -> command handed out, per step since the start.
    pub fn step_timing(&self) -> &StepTiming {
        &self.step_timing
    }
    /// The step's last input (or deadline) -> command handed out, per step since the start.
    pub fn step_work(&self) -> &StepTiming {
        &self.step_work
    }

    fn min_samples(&self) -> usize {
        self.settings.learner.min_samples.max(2)
    }

    fn start_training(&mut self, out: &mut dyn Outputs) {
        self.training = true;
        out.train(TrainJob {
            learner: Arc::clone(&self.learner),
            data: self.data.clone(),
            version: self.next_version,
            seed: self.settings.arbiter.seed,
            k_mode: self.settings.k_mode,
        });
    }

    fn status(&self) -> ArbiterStatus {
        ArbiterStatus {
            header: Header::now(&self.settings.frame_id),
            model_version: self.arb.model_version(),
            last_episode_processed: self.last_episode_processed,
            dataset_size: self.data.len() as u64,
            queries_total: self.queries_total,
            last_retrain_s: self.last_retrain_s,
            gate: self.arb.gate_name().to_owned(),
            predictor: self.settings.predictor.clone(),
            recording_ok: !matches!(self.rec.state, RecordingState::Failed { .. }),
            labels_unrecorded: self.rec.lost(),
            observations_refused: self.arb.counters().refused_observations,
        }
    }

    fn emit_all(&mut self, outs: impl IntoIterator<Item = Outcome>, out: &mut dyn Outputs) {
        for o in outs {
            self.emit(o, out);
        }
        // Requests for the step now open (on demand), after the outcomes of the ones before.
        for a in self.arb.take_asks() {
            out.expert_request(ExpertRequest {
                header: Header::now(&self.settings.frame_id),
                episode: a.episode,
                step: a.step,
                data: a.state,
                reason: a.reason.as_str().to_owned(),
                robot: self.robot.clone(),
                ucb: a.ucb,
                tau: a.tau,
                sigma: a.sigma,
                risk: a.risk,
                constraint: a.constraint,
            });
        }
    }

    /// Sends a Handover when the step's actor is not the one in control so far.
    fn handover(&mut self, d: &Decision, expert_asked: bool, out: &mut dyn Outputs) {
        let Some(in_control) = Source::from_code(d.source).and_then(Handover::in_control_of) else {
            return;
        };
        if self.in_control == Some(in_control) {
            return;
        }
        self.in_control = Some(in_control);
        let reason = if in_control == Handover::IN_CONTROL_SAFE
            && expert_asked
            && d.reason == "expert_missing"
        {
            "expert_pending".to_owned()
        } else {
            d.reason.clone()
        };
        out.handover(Handover {
            header: Header::now(&self.settings.frame_id),
            episode: d.episode,
            step: d.step,
            in_control,
            reason,
            ucb: d.ucb,
            tau: d.tau,
        });
    }

    /// One observation's outcome: the command, then the query on disk, then the Decision that
    /// acknowledges it (or says it is not a query: the label could not be recorded).
    fn emit(&mut self, o: Outcome, out: &mut dyn Outputs) {
        let frame = &self.settings.frame_id;
        let mut decision = o.decision;
        if !frame.is_empty() {
            decision.header.frame_id = frame.clone();
        }
        if let Some(mut cmd) = o.command {
            if let Some(locked) = &self.lock_command {
                cmd.data.clone_from(locked);
                cmd.model_version = 0;
                decision.source = Source::Fallback.code();
                decision.reason = "locked".to_owned();
            }
            if !frame.is_empty() {
                cmd.header.frame_id = frame.clone();
            }
            out.command(cmd);
            let handed = Instant::now();
            self.step_timing
                .record(handed.saturating_duration_since(o.opened));
            self.step_work
                .record(handed.saturating_duration_since(o.opened + o.latency));
            self.handover(&decision, o.expert_asked, out);
            self.last_latency = Some(o.latency);
            self.max_latency = self.max_latency.max(o.latency);
            self.last_source = Source::from_code(decision.source);
        }
        if let Some(q) = &o.query {
            let durable = matches!(self.rec.state, RecordingState::Off) || self.rec.query(q);
            if durable {
                match self.data.push(&q.observation, &q.expert_action) {
                    Ok(()) => {
                        self.queries_total += 1;
                        if let Some(f) = self.fleet.as_mut() {
                            out.fleet_query(f.query(q));
                        }
                    }
                    // Validated by the arbiter; cannot happen, but must not be acknowledged.
                    Err(e) => {
                        log::error!("query not added to D: {e}");
                        decision.query = false;
                    }
                }
            } else {
                decision.query = false;
            }
        }
        self.rec.decision(&decision);
        out.decision(decision);
    }

    fn flush_logs(&mut self, retrain: Option<Duration>) {
        let version = self.arb.model_version();
        let k = self.gate_cfg.k;
        for l in self.waiting_logs.drain(..) {
            log::info!(
                "episode {:>4}  return {:>9}  steps {:>5}  queries {:>4}  expert share {:>5.1}%  fallback {:>3}  idle {:>3}{}  retrain {:>7}  model v{}  k {:.3}",
                l.episode,
                l.episode_return.map_or("-".to_owned(), |r| format!("{r:.2}")),
                l.stats.steps,
                l.stats.queries - l.unrecorded.min(l.stats.queries),
                100.0 * l.stats.expert_share(),
                l.stats.fallback,
                l.stats.idle,
                if l.unrecorded > 0 {
                    format!("  NOT RECORDED {}", l.unrecorded)
                } else {
                    String::new()
                },
                retrain.map_or("-".to_owned(), |d| format!("{:.3}s", d.as_secs_f64())),
                version,
                k,
            );
        }
    }
}

fn publish_policy(out: &mut dyn Outputs, m: &Model) {
    match m.novice.to_bytes() {
        Ok(bytes) => out.policy(PolicyUpdate {
            header: Header::now(""),
            model_version: m.version,
            format: PolicyUpdate::FORMAT_SAFETENSORS_V1.to_owned(),
            model: bytes,
        }),
        Err(e) => log::error!("serialising policy {}: {e}", m.version),
    }
}

// ---- learner: fleet (src/fleet/client.rs holds the logic) ----
impl ArbiterNode {
    /// The fleet's view of this arbiter (`learner: fleet`).
    pub fn fleet(&self) -> Option<&FleetClient> {
        self.fleet.as_ref()
    }

    /// `/fleet/ack`: acknowledged queries are dropped; a waiting END goes on when its round is
    /// done.
    pub fn on_fleet_ack(&mut self, a: FleetAck, out: &mut dyn Outputs) {
        let Some(f) = self.fleet.as_mut() else {
            return;
        };
        if let Some(e) = f.on_ack(&a) {
            self.fleet_release(e, out);
        }
    }

    /// `/fleet/model`: swapped in now (real time, or at the END waiting for it), else at the
    /// next episode boundary.
    pub fn on_fleet_model(&mut self, m: FleetModel, out: &mut dyn Outputs) {
        let Some(f) = self.fleet.as_mut() else {
            return;
        };
        match f.on_model(&m) {
            Ok(Some(u)) => self.fleet_swap(u, out),
            Ok(None) => {}
            Err(e) => {
                self.on_malformed("fleet model", &format_args!("{e}"));
                log::error!(
                    "fleet model refused: {e}; keeping model {}",
                    self.arb.model_version()
                );
            }
        }
        // An END waiting for this model (its round's ack came first) goes on.
        if let Some(e) = self.fleet.as_mut().and_then(FleetClient::try_release) {
            self.fleet_release(e, out);
        }
    }

    fn fleet_swap(&mut self, u: crate::fleet::client::FleetUpdate, out: &mut dyn Outputs) {
        let k = if u.k.is_finite() { u.k } else { self.fixed_k };
        log::info!(
            "fleet model v{} (round {}) swapped in, k {k:.3}",
            u.model.version,
            u.round
        );
        self.next_version = self.next_version.max(u.model.version + 1);
        if k != self.gate_cfg.k {
            let mut g = self.gate_cfg.clone();
            g.k = k;
            match build_gate(&g) {
                Ok(gate) => {
                    self.arb.set_gate(gate);
                    self.gate_cfg = g;
                    self.k_calibrated = u.k.is_finite();
                    self.k_source = if self.k_calibrated {
                        format!("the fleet learner's, model {}", u.model.version)
                    } else {
                        "parameter".to_owned()
                    };
                }
                Err(e) => log::error!("fleet k = {k} refused by the gate: {e}"),
            }
        }
        publish_policy(out, &u.model);
        self.arb.set_model(Some(Arc::new(u.model)));
    }

    /// At an episode boundary: the model kept for it.
    fn fleet_boundary(&mut self, out: &mut dyn Outputs) {
        if let Some(u) = self.fleet.as_mut().and_then(FleetClient::take_pending) {
            self.fleet_swap(u, out);
        }
    }

    fn fleet_end_episode(
        &mut self,
        ev: &EpisodeEvent,
        stats: &EpisodeStats,
        now: Instant,
        out: &mut dyn Outputs,
    ) {
        self.fleet_boundary(out);
        let Some(f) = self.fleet.as_mut() else {
            return;
        };
        let queries = stats
            .queries
            .saturating_sub(self.waiting_logs.last().map_or(0, |l| l.unrecorded));
        out.fleet_progress(f.progress(
            ev.episode,
            ev.episode_return,
            ev.length,
            queries,
            stats.expert,
            stats.idle,
        ));
        if f.end_episode(ev.episode, now) {
            self.fleet_release(ev.episode, out);
        }
    }

    /// Episode `e` counts as processed: the status says so (the lockstep sim goes on).
    fn fleet_release(&mut self, e: u32, out: &mut dyn Outputs) {
        self.fleet_boundary(out);
        self.last_episode_processed = self.last_episode_processed.max(i64::from(e));
        self.flush_logs(None);
        out.status(self.status());
    }

    fn fleet_tick(&mut self, now: Instant, out: &mut dyn Outputs) {
        let Some(f) = self.fleet.as_mut() else {
            return;
        };
        let (resend, released) = f.poll(now);
        for q in resend {
            out.fleet_query(q);
        }
        if let Some(e) = released {
            log::warn!(
                "learner away: no round {e} from the fleet learner in {:.1} s; going on with model {}",
                f.timeout().as_secs_f64(),
                self.arb.model_version()
            );
            self.fleet_release(e, out);
        }
    }
}
