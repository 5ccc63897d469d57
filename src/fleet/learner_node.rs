//! `bagger learner` as a type: the fleet's learner without DDS, one method per event and an
//! [`Outputs`] trait, as [`crate::ros::arbiter_node::ArbiterNode`].
//!
//! Events: [`on_queries`](LearnerNode::on_queries) (a batch of FleetQuery),
//! [`on_progress`](LearnerNode::on_progress) (a robot processed an episode END),
//! [`on_trained`](LearnerNode::on_trained) (a finished retrain), [`on_tick`](LearnerNode::on_tick)
//! (1 Hz: the ack, a real-time retrain, the recording's retry), [`shutdown`](LearnerNode::shutdown).
//!
//! Invariants (tested in `tests/fleet_learner.rs`):
//! - acknowledged means durable: a query counts in a FleetAck (and in D) only once it is
//!   written and fsynced in the learner's bag (`record_dir`; without one, nothing is recorded
//!   and a query counts on receipt);
//! - each (robot, seq) is in D once: a resent or replayed query is dropped;
//! - a lockstep round e is complete when `robots` robots have reported an episode >= e and
//!   every seq up to the `last_seq` each reported for its first such episode is durable; then
//!   the learner retrains on the fleet's D (if it holds `min_samples`), publishes FleetModel
//!   (round e), then FleetAck (round_done e). Rounds a late robot skipped are done together;
//! - mode realtime: retrains whenever idle and queries came since the last retrain, at most
//!   every `retrain_period_ms`; rounds complete without a retrain of their own;
//! - a restart on the same `record_dir` gives back D (same order), the acked seqs, the
//!   reported progress, the last round and the model version: the bag holds every durable
//!   query (`/fleet/queries`), every progress (`/fleet/progress`) and every round's ack
//!   (`/fleet/ack`).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::learner_params::LearnerSettings;
use crate::arbiter::Mode;
use crate::core::dataset::Dataset;
use crate::core::learner::Learner;
use crate::msgs::{FleetAck, FleetModel, FleetProgress, FleetQuery, Header, RosMessage, Time};
use crate::record::{read_bag, BagWriter, RecordError, RecordedMessage, TopicQos};
use crate::ros::arbiter_node::{TrainJob, TrainResult};
use crate::ros::RosError;

/// Where the learner's outputs go: DDS publishers and a blocking pool in `bagger learner`,
/// vectors in a test.
pub trait Outputs {
    /// The latched `/fleet/ack`.
    fn ack(&mut self, a: FleetAck);
    /// The latched `/fleet/model`.
    fn model(&mut self, m: FleetModel);
    /// Runs `job` off the event loop; its result goes to [`LearnerNode::on_trained`].
    fn train(&mut self, job: TrainJob);
}

/// What the learner starts from.
pub struct LearnerInit {
    pub settings: LearnerSettings,
    /// The bag directory (`record_dir`); an existing bag there is resumed.
    pub record_dir: Option<PathBuf>,
}

/// What the learner knows of one robot.
#[derive(Debug, Clone, Default)]
struct RobotState {
    /// Every seq up to this one is durable.
    acked: u64,
    /// Durable seqs above `acked + 1` (arrived out of order).
    above: BTreeSet<u64>,
    /// Reported episodes -> the robot's last seq up to that END.
    progress: BTreeMap<u32, u64>,
}

impl RobotState {
    fn has(&self, seq: u64) -> bool {
        seq <= self.acked || self.above.contains(&seq)
    }
    fn add(&mut self, seq: u64) {
        self.above.insert(seq);
        while self.above.remove(&(self.acked + 1)) {
            self.acked += 1;
        }
    }
    /// Whether round `e` may close for this robot: it reported an episode >= e, and the
    /// queries up to that END are durable.
    fn ready_for(&self, e: u32) -> bool {
        self.progress
            .range(e..)
            .next()
            .is_some_and(|(_, last)| self.acked >= *last)
    }
    fn last_episode(&self) -> Option<u32> {
        self.progress.keys().next_back().copied()
    }
}

/// Topics in the learner's bag.
const BAG_QUERIES: &str = super::QUERIES_TOPIC;
const BAG_PROGRESS: &str = super::PROGRESS_TOPIC;
const BAG_ACK: &str = super::ACK_TOPIC;

const QUERY_QOS: TopicQos = TopicQos {
    reliable: true,
    transient_local: false,
    depth: super::QUERIES_DEPTH as u32,
};
const PROGRESS_QOS: TopicQos = TopicQos {
    reliable: true,
    transient_local: false,
    depth: super::PROGRESS_DEPTH as u32,
};
const ACK_QOS: TopicQos = TopicQos {
    reliable: true,
    transient_local: true,
    depth: 1,
};

/// The least time between two attempts to reopen a failed recording.
const RETRY_INTERVAL: Duration = Duration::from_secs(1);

/// The fleet's learner without DDS. See the module docs.
pub struct LearnerNode {
    settings: LearnerSettings,
    learner: Arc<Learner>,
    data: Dataset,
    robots: BTreeMap<String, RobotState>,
    dir: Option<PathBuf>,
    writer: Option<BagWriter>,
    last_attempt: Option<Instant>,
    round_done: i64,
    /// The round the running retrain closes (None: a real-time retrain, or none running).
    training_round: Option<i64>,
    training: bool,
    model_version: u64,
    next_version: u64,
    /// D's size at the start of the last retrain (real time: retrain when it grew).
    trained_on: usize,
    last_train_start: Option<Instant>,
    last_retrain_s: f64,
    dropped_duplicates: u64,
    refused: u64,
    /// Queries received that could not be recorded (not acked; the robot resends them).
    unrecorded: u64,
}

impl LearnerNode {
    /// Builds the learner; with a `record_dir` holding a bag, D, the acked seqs, the progress
    /// and the last round come back from it.
    pub fn new(init: LearnerInit) -> Result<LearnerNode, RosError> {
        let LearnerInit {
            settings,
            record_dir,
        } = init;
        let obs_dim = settings.task.arbiter.obs_dim;
        let act_dim = settings.task.arbiter.bounds.dim();
        let mut node = LearnerNode {
            learner: Arc::new(Learner::new(settings.task.learner.clone())),
            data: Dataset::new(obs_dim, act_dim),
            robots: BTreeMap::new(),
            dir: record_dir.clone(),
            writer: None,
            last_attempt: None,
            round_done: -1,
            training_round: None,
            training: false,
            model_version: 0,
            next_version: 1,
            trained_on: 0,
            last_train_start: None,
            last_retrain_s: 0.0,
            dropped_duplicates: 0,
            refused: 0,
            unrecorded: 0,
            settings,
        };
        if let Some(dir) = &record_dir {
            let prior = if dir.exists() {
                node.resume_from(dir)?
            } else {
                Vec::new()
            };
            node.open(dir, prior);
        }
        Ok(node)
    }

    /// Reads the bag in `dir` back: D, seqs, progress, last round.
    fn resume_from(&mut self, dir: &Path) -> Result<Vec<crate::record::FileInfo>, RosError> {
        let bag = read_bag(dir)?;
        let mut queries = 0usize;
        for m in &bag.messages {
            if is::<FleetQuery>(m, BAG_QUERIES) {
                match m.decode::<FleetQuery>() {
                    Ok(q) => {
                        if self.is_new(&q) && self.accept(&q).is_ok() {
                            queries += 1;
                        }
                    }
                    Err(e) => log::warn!("skipping an undecodable fleet query: {e}"),
                }
            } else if is::<FleetProgress>(m, BAG_PROGRESS) {
                match m.decode::<FleetProgress>() {
                    Ok(p) => self.note_progress(&p),
                    Err(e) => log::warn!("skipping an undecodable fleet progress: {e}"),
                }
            } else if is::<FleetAck>(m, BAG_ACK) {
                match m.decode::<FleetAck>() {
                    Ok(a) => {
                        self.round_done = self.round_done.max(a.round_done);
                        self.model_version = self.model_version.max(a.model_version);
                    }
                    Err(e) => log::warn!("skipping an undecodable fleet ack: {e}"),
                }
            }
        }
        self.next_version = self.model_version + 1;
        if !bag.files.is_empty() {
            log::info!(
                "resumed the fleet's D from {}: {queries} queries of {} robots, round {} done, model v{}",
                dir.display(),
                self.robots.len(),
                self.round_done,
                self.model_version
            );
        }
        Ok(bag.files)
    }

    fn open(&mut self, dir: &Path, prior: Vec<crate::record::FileInfo>) {
        self.last_attempt = Some(Instant::now());
        match BagWriter::create(dir, prior).and_then(|w| {
            w.write_metadata_yaml()?;
            Ok(w)
        }) {
            Ok(w) => {
                log::info!("recording the fleet's queries to {}", w.path().display());
                self.writer = Some(w);
            }
            Err(e) => log::error!(
                "recording to {} failed: {e}; queries are not acknowledged until it is back",
                dir.display()
            ),
        }
    }

    fn retry(&mut self, now: Instant) {
        let Some(dir) = self.dir.clone() else {
            return;
        };
        if self.writer.is_some()
            || self
                .last_attempt
                .is_some_and(|t| now.saturating_duration_since(t) < RETRY_INTERVAL)
        {
            return;
        }
        self.last_attempt = Some(now);
        match read_bag(&dir) {
            Ok(bag) => self.open(&dir, bag.files),
            Err(e) => log::error!("reading {} to record again: {e}", dir.display()),
        }
    }

    fn fail(&mut self, e: RecordError) {
        if let Some(w) = self.writer.take() {
            let f = w.abandon();
            log::error!(
                "recording the fleet's queries failed: {e}; {f} is kept up to its last sync; \
                 retrying every {}s",
                RETRY_INTERVAL.as_secs()
            );
        }
        self.last_attempt = Some(Instant::now());
    }

    /// Writes `f(writer)` and fsyncs; `false` (nothing durable) without a working recording.
    fn record(&mut self, f: impl FnOnce(&mut BagWriter) -> Result<(), RecordError>) -> bool {
        let Some(w) = self.writer.as_mut() else {
            return false;
        };
        match f(w).and_then(|_| w.sync()) {
            Ok(()) => true,
            Err(e) => {
                self.fail(e);
                false
            }
        }
    }

    /// Checks a query and adds it to D and its robot's seqs.
    fn accept(&mut self, q: &FleetQuery) -> Result<(), String> {
        if q.robot.is_empty() || q.seq == 0 {
            return Err(format!(
                "robot {:?} seq {}: no robot name or seq 0",
                q.robot, q.seq
            ));
        }
        self.data
            .push(&q.sample.observation, &q.sample.expert_action)
            .map_err(|e| e.to_string())?;
        self.robots.entry(q.robot.clone()).or_default().add(q.seq);
        Ok(())
    }

    fn note_progress(&mut self, p: &FleetProgress) {
        let r = self.robots.entry(p.robot.clone()).or_default();
        r.progress.entry(p.episode).or_insert(p.last_seq);
    }

    fn is_new(&self, q: &FleetQuery) -> bool {
        !self.robots.get(&q.robot).is_some_and(|r| r.has(q.seq))
    }

    /// Before the first ack: the last ack (latched); a model again for a resumed D.
    pub fn start(&mut self, now: Instant, out: &mut dyn Outputs) {
        out.ack(self.ack());
        if self.data.len() >= self.min_samples() {
            log::info!("training on the {} resumed queries", self.data.len());
            self.start_training(None, now, out);
        }
    }

    /// A batch of queries (one or more): the new ones are recorded and fsynced together, then
    /// added to D and acknowledged; duplicates are dropped.
    pub fn on_queries(&mut self, qs: Vec<FleetQuery>, now: Instant, out: &mut dyn Outputs) {
        let obs_dim = self.data.obs_dim();
        let act_dim = self.data.act_dim();
        let mut fresh: Vec<FleetQuery> = Vec::new();
        for q in qs {
            if q.robot.is_empty() || q.seq == 0 {
                self.refuse(&q, "no robot name or seq 0");
                continue;
            }
            if q.sample.observation.len() != obs_dim
                || q.sample.expert_action.len() != act_dim
                || q.sample.observation.iter().any(|x| !x.is_finite())
                || q.sample.expert_action.iter().any(|x| !x.is_finite())
            {
                self.refuse(&q, "sample not of the task's sizes or not finite");
                continue;
            }
            if !self.is_new(&q) || fresh.iter().any(|f| f.robot == q.robot && f.seq == q.seq) {
                self.dropped_duplicates += 1;
                continue;
            }
            fresh.push(q);
        }
        if fresh.is_empty() {
            return;
        }
        if self.dir.is_some() {
            self.retry(now);
            let batch = &fresh;
            let durable = self.record(|w| {
                for q in batch {
                    w.write(
                        BAG_QUERIES,
                        &QUERY_QOS,
                        q,
                        now_ns(),
                        q.header.stamp.as_nanos(),
                    )?;
                }
                Ok(())
            });
            if !durable {
                self.unrecorded += fresh.len() as u64;
                return;
            }
        }
        for q in &fresh {
            if let Err(e) = self.accept(q) {
                log::error!("query {} of {} not added to D: {e}", q.seq, q.robot);
            }
        }
        out.ack(self.ack());
        self.advance(now, out);
    }

    fn refuse(&mut self, q: &FleetQuery, why: &str) {
        self.refused += 1;
        if self.refused % 100 == 1 {
            log::warn!(
                "refused query {} of {:?}: {why} ({} refused so far)",
                q.seq,
                q.robot,
                self.refused
            );
        }
    }

    /// A robot processed an episode END.
    pub fn on_progress(&mut self, p: FleetProgress, now: Instant, out: &mut dyn Outputs) {
        if p.robot.is_empty() {
            log::warn!("progress without a robot name, episode {}", p.episode);
            return;
        }
        let known = self
            .robots
            .get(&p.robot)
            .is_some_and(|r| r.progress.contains_key(&p.episode));
        if known {
            return;
        }
        if self.dir.is_some() {
            self.retry(now);
            if !self.record(|w| {
                w.write(
                    BAG_PROGRESS,
                    &PROGRESS_QOS,
                    &p,
                    now_ns(),
                    p.header.stamp.as_nanos(),
                )
            }) {
                // Not durable: not counted; the robot's progress comes again with its next END
                // (and its arbiter waits at most learner_timeout_ms).
                log::warn!(
                    "progress of {} episode {} not recorded: not counted",
                    p.robot,
                    p.episode
                );
                return;
            }
        }
        log::info!(
            "{} episode {:>4}  return {:>9.2}  steps {:>5}  queries {:>4}  expert {:>4}  idle {:>4}  last seq {}",
            p.robot,
            p.episode,
            p.episode_return,
            p.length,
            p.queries,
            p.expert_steps,
            p.idle_steps,
            p.last_seq
        );
        if self.robots.len() > self.settings.robots && !self.robots.contains_key(&p.robot) {
            log::warn!(
                "robot {} is one more than robots:={}: rounds wait for it too",
                p.robot,
                self.settings.robots
            );
        }
        self.note_progress(&p);
        self.advance(now, out);
    }

    /// The highest round that may close now: every one of at least `robots` robots reported an
    /// episode >= it, with its queries up to that END durable.
    fn closable_round(&self) -> Option<i64> {
        if self.robots.len() < self.settings.robots {
            return None;
        }
        let target = self
            .robots
            .values()
            .map(|r| r.last_episode())
            .collect::<Option<Vec<u32>>>()?
            .into_iter()
            .min()?;
        if i64::from(target) <= self.round_done {
            return None;
        }
        // Round `target` covers every round between: all close with it, if its data is in.
        let ready = self.robots.values().all(|r| r.ready_for(target));
        ready.then_some(i64::from(target))
    }

    /// Closes the next round when it can (lockstep: by a retrain); in real time rounds close at
    /// once and retrains follow the clock.
    fn advance(&mut self, now: Instant, out: &mut dyn Outputs) {
        if self.training {
            return;
        }
        let Some(round) = self.closable_round() else {
            return;
        };
        let realtime = self.settings.task.arbiter.mode == Mode::Realtime;
        if realtime || self.data.len() < self.min_samples() {
            if !realtime {
                log::info!(
                    "round {round}: D has {} samples (< {}): no retrain",
                    self.data.len(),
                    self.min_samples()
                );
            }
            self.finish_round(round, out);
            return;
        }
        self.start_training(Some(round), now, out);
    }

    fn finish_round(&mut self, round: i64, out: &mut dyn Outputs) {
        self.round_done = self.round_done.max(round);
        let ack = self.ack();
        if self.dir.is_some() {
            let a = ack.clone();
            let _ = self.record(|w| w.write(BAG_ACK, &ACK_QOS, &a, now_ns(), now_ns()));
        }
        out.ack(ack);
    }

    fn start_training(&mut self, round: Option<i64>, now: Instant, out: &mut dyn Outputs) {
        self.training = true;
        self.training_round = round;
        self.trained_on = self.data.len();
        self.last_train_start = Some(now);
        out.train(TrainJob::new(
            Arc::clone(&self.learner),
            self.data.clone(),
            self.next_version,
            self.settings.task.arbiter.seed,
            self.settings.task.k_mode,
        ));
    }

    /// A retrain finished: publish its model, then close its round.
    pub fn on_trained(&mut self, t: TrainResult, now: Instant, out: &mut dyn Outputs) {
        self.training = false;
        self.last_retrain_s = t.took().as_secs_f64();
        let data_len = t.data_len();
        let round = self.training_round.take();
        match t.into_result() {
            Ok((m, choice)) => match m.to_bytes() {
                Ok(bytes) => {
                    self.model_version = m.version;
                    self.next_version = m.version + 1;
                    log::info!(
                        "model v{} trained on {data_len} samples of {} robots in {:.3} s ({} bytes){}",
                        m.version,
                        self.robots.len(),
                        self.last_retrain_s,
                        bytes.len(),
                        round.map_or(String::new(), |r| format!(", round {r}"))
                    );
                    out.model(FleetModel {
                        header: Header::now(""),
                        model_version: m.version,
                        round: round.unwrap_or(-1),
                        dataset_size: data_len as u64,
                        k: choice.k(f64::NAN),
                        format: FleetModel::FORMAT_MODEL_V1.to_owned(),
                        model: bytes,
                    });
                }
                Err(e) => log::error!("serialising model {}: {e}", m.version),
            },
            Err(e) => log::error!(
                "retraining on {data_len} samples failed: {e}; keeping model {}",
                self.model_version
            ),
        }
        match round {
            Some(r) => self.finish_round(r, out),
            None => out.ack(self.ack()),
        }
        self.advance(now, out);
    }

    /// Once a second: the ack; in real time a retrain when idle, D grew and the period passed.
    pub fn on_tick(&mut self, now: Instant, out: &mut dyn Outputs) {
        self.retry(now);
        out.ack(self.ack());
        let realtime = self.settings.task.arbiter.mode == Mode::Realtime;
        if realtime
            && !self.training
            && self.data.len() > self.trained_on
            && self.data.len() >= self.min_samples()
            && self
                .last_train_start
                .is_none_or(|t| now.saturating_duration_since(t) >= self.settings.retrain_period)
        {
            self.start_training(None, now, out);
        }
    }

    /// Closes the recording.
    pub fn shutdown(&mut self) {
        if let Some(mut w) = self.writer.take() {
            if let Err(e) = w.close() {
                log::error!("closing the recording: {e}");
            }
        }
        log::info!(
            "stopped: D {} samples of {} robots, round {} done, model v{}, {} duplicates dropped, {} refused",
            self.data.len(),
            self.robots.len(),
            self.round_done,
            self.model_version,
            self.dropped_duplicates,
            self.refused
        );
    }

    /// The FleetAck now.
    pub fn ack(&self) -> FleetAck {
        FleetAck {
            header: Header::now(""),
            robots: self.robots.keys().cloned().collect(),
            acked_seq: self.robots.values().map(|r| r.acked).collect(),
            round_done: self.round_done,
            model_version: self.model_version,
            dataset_size: self.data.len() as u64,
        }
    }

    // ---- views ----

    pub fn dataset(&self) -> &Dataset {
        &self.data
    }
    pub fn round_done(&self) -> i64 {
        self.round_done
    }
    pub fn model_version(&self) -> u64 {
        self.model_version
    }
    pub fn training(&self) -> bool {
        self.training
    }
    pub fn dropped_duplicates(&self) -> u64 {
        self.dropped_duplicates
    }
    /// Queries that could not be recorded (not acknowledged).
    pub fn unrecorded(&self) -> u64 {
        self.unrecorded
    }
    pub fn last_retrain_s(&self) -> f64 {
        self.last_retrain_s
    }
    /// The file being written, when recording.
    pub fn recording_path(&self) -> Option<&Path> {
        self.writer.as_ref().map(|w| w.path())
    }
    pub fn settings(&self) -> &LearnerSettings {
        &self.settings
    }

    fn min_samples(&self) -> usize {
        self.settings.task.learner.min_samples.max(2)
    }
}

fn is<M: RosMessage>(m: &RecordedMessage, topic: &str) -> bool {
    m.type_name == M::type_name() && m.topic == topic
}

fn now_ns() -> u64 {
    Time::now().as_nanos()
}
