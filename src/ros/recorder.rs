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
//! A recording error never stops arbitration: the recorder turns itself off, says why in the
//! diagnostics ([`RecordingState::Failed`]) and the node carries on.

use std::path::Path;

use super::diagnostics::RecordingState;
use super::qos;
use crate::msgs::{Command, Decision, EpisodeEvent, Observation, QueriedSample, RosMessage};
use crate::record::{BagWriter, FileInfo, TopicQos};

/// The resolved topic names the recorder writes to.
#[derive(Debug, Clone)]
pub struct RecorderTopics {
    pub queries: String,
    pub decisions: String,
    pub observation: String,
    pub novice: String,
    pub expert: String,
    pub episode: String,
}

/// The arbiter's recorder (see the module docs).
pub struct Recorder {
    pub state: RecordingState,
    writer: Option<BagWriter>,
    topics: RecorderTopics,
    record_decisions: bool,
    record_inputs: bool,
    recorded: u64,
}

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
        }
    }

    /// Starts recording into `dir` (a new file after `prior_files`, when resuming). A failure
    /// is logged and reported in the state; arbitration goes on.
    pub fn open(&mut self, dir: &Path, prior_files: Vec<FileInfo>) {
        match BagWriter::create(dir, prior_files) {
            Ok(w) => {
                log::info!(
                    "recording queries{}{} to {}",
                    if self.record_decisions {
                        ", decisions"
                    } else {
                        ""
                    },
                    if self.record_inputs { ", inputs" } else { "" },
                    w.path().display()
                );
                self.state = RecordingState::Ok {
                    path: w.path().display().to_string(),
                    queries: 0,
                };
                self.writer = Some(w);
            }
            Err(e) => {
                self.state = RecordingState::Ok {
                    path: dir.display().to_string(),
                    queries: 0,
                };
                self.fail(e);
            }
        }
    }

    fn fail(&mut self, e: impl std::fmt::Display) {
        let path = match &self.state {
            RecordingState::Ok { path, .. } | RecordingState::Failed { path, .. } => path.clone(),
            RecordingState::Off => String::new(),
        };
        log::error!("recording to {path} failed: {e}; arbitration goes on without it");
        self.state = RecordingState::Failed {
            path,
            error: e.to_string(),
        };
        self.writer = None;
    }

    /// Records and syncs a query. `true` when it is on disk.
    pub fn query(&mut self, q: &QueriedSample) -> bool {
        let Some(w) = self.writer.as_mut() else {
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

    /// Records an episode event (an END is synced by the [`checkpoint`](Self::checkpoint) that
    /// follows it).
    pub fn episode(&mut self, ev: &EpisodeEvent) {
        let q = qos::as_recorded(&qos::reliable(qos::EPISODE_DEPTH));
        let topic = self.topics.episode.clone();
        self.write(&topic, &q, ev, ev.header.stamp.as_nanos());
    }

    /// Called once a second (temporary: recording does not come back after a failure yet).
    pub fn retry(&mut self, _now: std::time::Instant) {}

    /// Syncs what was written and rewrites metadata.yaml (at each episode end).
    pub fn checkpoint(&mut self) {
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
