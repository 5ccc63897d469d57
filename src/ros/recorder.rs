//! What `bagger arbiter` writes into its MCAP recording, and when.
//!
//! - Every query (`/queries`, QueriedSample), written and fsynced before the Decision that
//!   acknowledges it is published ([`Recorder::query`] returns whether it is on disk).
//! - With `record_decisions`, every Decision (on the node's `decision` topic).
//! - With `record_inputs`, every observation, novice command and expert command the node
//!   received, on their own channels (the node's resolved topic names, e.g. `/observation`, with
//!   the subscription's QoS in `offered_qos_profiles`, as `ros2 bag record` would write them),
//!   in the order the node handled them, before it handled them. Log time is the wall clock at
//!   receipt, publish time the message's header stamp. These are not fsynced one by one (they
//!   are on the control path); they are synced with the next query and at each episode end.
//!   With them `bagger replay` rebuilds every step, not only the queried ones.
//!
//! - Every episode START and END (`episode`, EpisodeEvent), whenever recording; an END is
//!   fsynced before [`Recorder::episode`] returns.
//!
//! Acknowledged means durable: [`Recorder::query`] returns `true` only when the query is written
//! and fsynced; the node acknowledges (and adds to D) only those. A recording error never stops
//! arbitration: the recorder gives the file up (cut back to its last sync, so it ends on a
//! complete record), counts every label it could not record ([`Recorder::lost`]), reports
//! [`RecordingState::Failed`] in the diagnostics, and retries, at most once a second (at the next
//! query, episode event or [`Recorder::retry`] from the node's 1 Hz tick), with a NEW file in the
//! same directory; `metadata.yaml` then lists every file. One ERROR per outage, one INFO when
//! recording is back (with the number of labels lost).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use super::diagnostics::RecordingState;
use super::qos;
use crate::msgs::{Command, Decision, EpisodeEvent, Observation, QueriedSample, RosMessage};
use crate::record::{read_bag, BagWriter, FileInfo, RecordError, TopicQos};

/// The resolved topic names the recorder writes to.
#[derive(Debug, Clone)]
pub struct RecorderTopics {
    pub queries: String,
    pub decisions: String,
    pub observation: String,
    pub novice: String,
    pub expert: String,
    /// Episode START / END events.
    pub episode: String,
}

impl RecorderTopics {
    /// The node's default topics under namespace `ns` (`/` or `/robot1`), without remapping.
    pub fn in_namespace(ns: &str) -> RecorderTopics {
        let ns = ns.trim_end_matches('/');
        let t = |name: &str| format!("{ns}/{name}");
        RecorderTopics {
            queries: t(crate::record::QUERIES_TOPIC),
            decisions: t("decision"),
            observation: t("observation"),
            novice: t("novice/command"),
            expert: t("expert/command"),
            episode: t(crate::record::EPISODE_TOPIC),
        }
    }
}

/// The arbiter's recorder (see the module docs).
pub struct Recorder {
    pub state: RecordingState,
    writer: Option<BagWriter>,
    topics: RecorderTopics,
    record_decisions: bool,
    record_inputs: bool,
    recorded: u64,
    dir: Option<PathBuf>,
    lost: u64,
    /// `lost` when the current outage began.
    lost_before_outage: u64,
    last_attempt: Option<Instant>,
}

/// The least time between two attempts to reopen a failed recording.
pub const RETRY_INTERVAL: Duration = Duration::from_secs(1);

impl Recorder {
    const QUERY_QOS: TopicQos = TopicQos {
        reliable: true,
        transient_local: false,
        depth: qos::DECISION_DEPTH as u32,
    };

    /// A recorder that records nothing until [`Recorder::open`].
    pub fn new(topics: RecorderTopics, record_decisions: bool, record_inputs: bool) -> Recorder {
        Recorder {
            state: RecordingState::Off,
            writer: None,
            topics,
            record_decisions,
            record_inputs,
            recorded: 0,
            dir: None,
            lost: 0,
            lost_before_outage: 0,
            last_attempt: None,
        }
    }

    /// Labels (queries) that could not be recorded, over the recorder's life.
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Queries recorded and fsynced, over the recorder's life.
    pub fn recorded(&self) -> u64 {
        self.recorded
    }

    /// The file being written, when recording.
    pub fn path(&self) -> Option<&Path> {
        self.writer.as_ref().map(|w| w.path())
    }

    /// Starts recording into `dir` (a new file after `prior_files`, when resuming). A failure
    /// is logged and reported in the state; arbitration goes on, and the recorder retries.
    pub fn open(&mut self, dir: &Path, prior_files: Vec<FileInfo>) {
        self.dir = Some(dir.to_owned());
        self.last_attempt = Some(Instant::now());
        match BagWriter::create(dir, prior_files).and_then(|w| {
            w.write_metadata_yaml()?;
            Ok(w)
        }) {
            Ok(w) => {
                log::info!(
                    "recording queries, episode events{}{} to {}",
                    if self.record_decisions {
                        ", decisions"
                    } else {
                        ""
                    },
                    if self.record_inputs { ", inputs" } else { "" },
                    w.path().display()
                );
                self.set_ok(&w);
                self.writer = Some(w);
            }
            Err(e) => {
                self.state = RecordingState::Ok {
                    path: dir.display().to_string(),
                    queries: 0,
                    lost: self.lost,
                };
                self.fail(e);
            }
        }
    }

    fn set_ok(&mut self, w: &BagWriter) {
        self.state = RecordingState::Ok {
            path: w.path().display().to_string(),
            queries: self.recorded,
            lost: self.lost,
        };
    }

    fn fail(&mut self, e: RecordError) {
        let file = self.writer.take().map(BagWriter::abandon);
        let error = e.to_string();
        match &mut self.state {
            RecordingState::Failed {
                error: last, lost, ..
            } => {
                // The same outage: no new ERROR.
                log::debug!("recording still failing: {error}");
                *last = error;
                *lost = self.lost;
            }
            other => {
                let path = match other {
                    RecordingState::Ok { path, .. } => path.clone(),
                    _ => String::new(),
                };
                log::error!(
                    "recording to {path} failed: {error}; labels are not acknowledged until it \
                     is back (retrying every {}s{})",
                    RETRY_INTERVAL.as_secs(),
                    file.map(|f| format!(", {f} is kept up to its last sync"))
                        .unwrap_or_default()
                );
                self.lost_before_outage = self.lost;
                self.state = RecordingState::Failed {
                    path,
                    error,
                    lost: self.lost,
                };
            }
        }
        self.last_attempt = Some(Instant::now());
    }

    fn count_lost(&mut self) {
        self.lost += 1;
        if let RecordingState::Failed { lost, .. } | RecordingState::Ok { lost, .. } =
            &mut self.state
        {
            *lost = self.lost;
        }
    }

    /// Reopens a failed recording in a new file of the same directory, at most once per
    /// [`RETRY_INTERVAL`]. Does nothing while recording or when recording is off. The node
    /// calls it from its 1 Hz tick; `query` and `episode` call it too.
    pub fn retry(&mut self, now: Instant) {
        let Some(dir) = self.dir.clone() else {
            return;
        };
        if self.writer.is_some() {
            return;
        }
        if self
            .last_attempt
            .is_some_and(|t| now.saturating_duration_since(t) < RETRY_INTERVAL)
        {
            return;
        }
        self.last_attempt = Some(now);
        let reopened = read_bag(&dir).and_then(|bag| {
            let w = BagWriter::create(&dir, bag.files)?;
            if let Err(e) = w.write_metadata_yaml() {
                w.abandon();
                let _ = std::fs::remove_file(dir.join(".metadata.yaml.tmp"));
                return Err(e);
            }
            Ok(w)
        });
        match reopened {
            Ok(w) => {
                log::info!(
                    "recording again, to {} ({} labels lost while it failed)",
                    w.path().display(),
                    self.lost - self.lost_before_outage
                );
                self.set_ok(&w);
                self.writer = Some(w);
            }
            Err(e) => {
                self.fail(e);
                self.last_attempt = Some(now);
            }
        }
    }

    /// Records and fsyncs a query. `true` only when it is on disk; `false` counts a lost label
    /// (the node then neither acknowledges it nor adds it to D).
    pub fn query(&mut self, q: &QueriedSample) -> bool {
        if self.dir.is_none() {
            return false;
        }
        self.retry(Instant::now());
        let Some(w) = self.writer.as_mut() else {
            self.count_lost();
            return false;
        };
        let t = q.header.stamp.as_nanos();
        let r = w
            .write(&self.topics.queries, &Self::QUERY_QOS, q, now_ns(), t)
            .and_then(|_| w.sync());
        match r {
            Ok(()) => {
                self.recorded += 1;
                if let RecordingState::Ok { queries, .. } = &mut self.state {
                    *queries = self.recorded;
                }
                true
            }
            Err(e) => {
                self.fail(e);
                self.count_lost();
                false
            }
        }
    }

    /// Records an episode START or END (always, when recording). An END is fsynced, with all
    /// before it, and `metadata.yaml` rewritten, before this returns. `true` when it is written
    /// (and, for an END, on disk).
    pub fn episode(&mut self, ev: &EpisodeEvent) -> bool {
        if self.dir.is_none() {
            return false;
        }
        self.retry(Instant::now());
        let Some(w) = self.writer.as_mut() else {
            return false;
        };
        let q = qos::as_recorded(&qos::reliable(qos::EPISODE_DEPTH));
        let mut r = w.write(
            &self.topics.episode,
            &q,
            ev,
            now_ns(),
            ev.header.stamp.as_nanos(),
        );
        if r.is_ok() && ev.kind == EpisodeEvent::END {
            r = w.sync().and_then(|_| w.write_metadata_yaml());
        }
        match r {
            Ok(()) => true,
            Err(e) => {
                self.fail(e);
                false
            }
        }
    }

    /// Records a Decision when `record_decisions` is on.
    pub fn decision(&mut self, d: &Decision) {
        if !self.record_decisions {
            return;
        }
        let q = qos::as_recorded(&qos::reliable(qos::DECISION_DEPTH));
        let topic = self.topics.decisions.clone();
        self.write(&topic, &q, d, d.header.stamp.as_nanos());
    }

    /// Records a received observation when `record_inputs` is on.
    pub fn observation(&mut self, o: &Observation) {
        if !self.record_inputs {
            return;
        }
        let q = qos::as_recorded(&qos::reliable(qos::OBSERVATION_DEPTH));
        let topic = self.topics.observation.clone();
        self.write(&topic, &q, o, o.header.stamp.as_nanos());
    }

    /// Records a received novice command when `record_inputs` is on.
    pub fn novice(&mut self, c: &Command) {
        if !self.record_inputs {
            return;
        }
        let q = qos::as_recorded(&qos::reliable(qos::COMMAND_DEPTH));
        let topic = self.topics.novice.clone();
        self.write(&topic, &q, c, c.header.stamp.as_nanos());
    }

    /// Records a received expert command when `record_inputs` is on.
    pub fn expert(&mut self, c: &Command) {
        if !self.record_inputs {
            return;
        }
        let q = qos::as_recorded(&qos::reliable(qos::COMMAND_DEPTH));
        let topic = self.topics.expert.clone();
        self.write(&topic, &q, c, c.header.stamp.as_nanos());
    }

    fn write<M: RosMessage>(&mut self, topic: &str, q: &TopicQos, m: &M, publish_ns: u64) {
        let Some(w) = self.writer.as_mut() else {
            return;
        };
        if let Err(e) = w.write(topic, q, m, now_ns(), publish_ns) {
            self.fail(e);
        }
    }

    /// Syncs what was written and rewrites metadata.yaml (at each episode end).
    pub fn checkpoint(&mut self) {
        self.retry(Instant::now());
        let Some(w) = self.writer.as_mut() else {
            return;
        };
        if let Err(e) = w.sync().and_then(|_| w.write_metadata_yaml()) {
            self.fail(e);
        }
    }

    /// Closes the file (footer, summary, metadata.yaml).
    pub fn close(&mut self) {
        if let Some(mut w) = self.writer.take() {
            if let Err(e) = w.close() {
                log::error!("closing the recording: {e}");
            }
        }
    }
}

fn now_ns() -> u64 {
    crate::msgs::Time::now().as_nanos()
}
