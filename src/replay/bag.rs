//! Reading ROS 2 MCAP bags for replay and training.
//!
//! A bag is read whole into memory and walked by [`crate::record::scan_bytes`], the crate's one
//! MCAP reader (chunk CRCs checked, a file cut off mid-write read up to the cut), and its
//! payloads are decoded by [`crate::record::decode`], its one CDR decoder. Each configured *role*
//! (observation, novice command, expert command, queries, decisions) names a topic; the channel
//! that carries it is found by exact name (with or without the leading `/`), else by a unique
//! namespaced match (`/robot1/observation` for `observation`). Its message type comes from the
//! channel's ros2msg schema, or from an explicit type option when a bag has no schema.
//!
//! Readable types per role:
//!
//! | role | types |
//! |---|---|
//! | observation | `bagger_msgs/Observation`, `std_msgs/Float64MultiArray`, `sensor_msgs/JointState` |
//! | novice, expert | `bagger_msgs/Command`, `std_msgs/Float64MultiArray`, `sensor_msgs/JointState` |
//! | queries | `bagger_msgs/QueriedSample` |
//! | decisions | `bagger_msgs/Decision` |
//!
//! A JointState contributes the fields chosen in [`BagOptions::joint_fields`] (position by
//! default), concatenated in that order.
//!
//! Payloads are CDR with the 4-byte encapsulation header; its second byte gives the byte order
//! (`0x00` big endian, `0x01` little endian).
//!
//! Faults are [`BagError`]s whose `Display` is one line naming the file. A file cut off
//! mid-write (no end magic) is not an error: everything before the cut is returned, with a
//! warning in [`BagRoles::warnings`]. A single message that fails to decode is skipped and
//! counted in the warnings.
//!
//! The steps of a bag are assembled from what is read here by [`super::steps`].

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::msgs::{Command, Decision, Float64MultiArray, JointState, Observation, QueriedSample};
use crate::record::{self, decode, CdrError, Damage, FileState, RecordError};

/// A fault in one bag. `Display` is one line that starts with the file name.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("{path}: cannot read the file: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: a directory with no .mcap files")]
    NoFiles { path: String },
    #[error("{path}: empty file (0 bytes)")]
    EmptyFile { path: String },
    #[error("{path}: not an MCAP file (no MCAP magic at the start)")]
    NotMcap { path: String },
    #[error("{path}: the bag holds no messages")]
    NoMessages { path: String },
    #[error("{path}: missing schema: channel '{topic}' refers to schema id {schema_id}, which is not in the file")]
    MissingSchema {
        path: String,
        topic: String,
        schema_id: u16,
    },
    #[error("{path}: topic '{topic}' has no schema, so its type is unknown; name it with the {role} type option")]
    NoSchema {
        path: String,
        topic: String,
        role: &'static str,
    },
    #[error(
        "{path}: unknown message type '{found}' on topic '{topic}' ({role}); readable: {accepted}"
    )]
    UnknownType {
        path: String,
        topic: String,
        role: &'static str,
        found: String,
        accepted: String,
    },
    #[error("{path}: topic '{topic}' has type '{found}' but '{expected}' was asked for")]
    TypeMismatch {
        path: String,
        topic: String,
        found: String,
        expected: String,
    },
    #[error("{path}: topic '{topic}' has message encoding '{encoding}'; replay reads 'cdr'")]
    Encoding {
        path: String,
        topic: String,
        encoding: String,
    },
    #[error("{path}: topic '{topic}' has schema encoding '{encoding}'; replay reads 'ros2msg'")]
    SchemaEncoding {
        path: String,
        topic: String,
        encoding: String,
    },
    #[error("{path}: {source}")]
    Record {
        path: String,
        #[source]
        source: RecordError,
    },
    #[error("{path}: corrupt data after {messages} messages: {detail}")]
    Corrupt {
        path: String,
        messages: usize,
        detail: String,
    },
    #[error("{path}: no {role} topic '{topic}' (topics in the bag: {available})")]
    NoTopic {
        path: String,
        role: &'static str,
        topic: String,
        available: String,
    },
    #[error("{path}: {role} topic '{topic}' is ambiguous: {candidates}; name one in full")]
    Ambiguous {
        path: String,
        role: &'static str,
        topic: String,
        candidates: String,
    },
    #[error("{path}: no message on topic '{topic}' could be decoded as {ty}: {detail}")]
    Undecodable {
        path: String,
        topic: String,
        ty: String,
        detail: String,
    },
}

/// A JointState field to read as a vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointField {
    Position,
    Velocity,
    Effort,
}

impl std::str::FromStr for JointField {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "position" => Ok(JointField::Position),
            "velocity" => Ok(JointField::Velocity),
            "effort" => Ok(JointField::Effort),
            _ => Err(format!(
                "unknown JointState field '{s}' (position, velocity, effort)"
            )),
        }
    }
}

/// A message type replay can read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MsgType {
    Observation,
    Command,
    QueriedSample,
    Decision,
    Float64MultiArray,
    JointState,
}

impl MsgType {
    const ALL: [MsgType; 6] = [
        MsgType::Observation,
        MsgType::Command,
        MsgType::QueriedSample,
        MsgType::Decision,
        MsgType::Float64MultiArray,
        MsgType::JointState,
    ];

    /// `package/Name`.
    pub fn name(self) -> &'static str {
        match self {
            MsgType::Observation => "bagger_msgs/Observation",
            MsgType::Command => "bagger_msgs/Command",
            MsgType::QueriedSample => "bagger_msgs/QueriedSample",
            MsgType::Decision => "bagger_msgs/Decision",
            MsgType::Float64MultiArray => "std_msgs/Float64MultiArray",
            MsgType::JointState => "sensor_msgs/JointState",
        }
    }

    /// Parses `package/Name` or `package/msg/Name`.
    pub fn parse(s: &str) -> Option<MsgType> {
        let norm = normalize_type(s);
        Self::ALL.into_iter().find(|t| t.name() == norm)
    }
}

impl std::str::FromStr for MsgType {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        MsgType::parse(s).ok_or_else(|| {
            let all: Vec<&str> = MsgType::ALL.iter().map(|t| t.name()).collect();
            format!("unknown message type '{s}' (known: {})", all.join(", "))
        })
    }
}

/// `pkg/msg/Name` -> `pkg/Name`.
fn normalize_type(s: &str) -> String {
    s.trim().replacen("/msg/", "/", 1)
}

/// The roles a topic can play.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Role {
    Observation,
    Novice,
    Expert,
    Queries,
    Decisions,
}

impl Role {
    const ALL: [Role; 5] = [
        Role::Observation,
        Role::Novice,
        Role::Expert,
        Role::Queries,
        Role::Decisions,
    ];

    fn as_str(self) -> &'static str {
        match self {
            Role::Observation => "observation",
            Role::Novice => "novice",
            Role::Expert => "expert",
            Role::Queries => "queries",
            Role::Decisions => "decisions",
        }
    }

    fn accepted(self) -> &'static [MsgType] {
        match self {
            Role::Observation => &[
                MsgType::Observation,
                MsgType::Float64MultiArray,
                MsgType::JointState,
            ],
            Role::Novice | Role::Expert => &[
                MsgType::Command,
                MsgType::Float64MultiArray,
                MsgType::JointState,
            ],
            Role::Queries => &[MsgType::QueriedSample],
            Role::Decisions => &[MsgType::Decision],
        }
    }
}

/// What to read from a bag. Topic names are relative or absolute ROS names.
#[derive(Debug, Clone)]
pub struct BagOptions {
    pub observation_topic: String,
    pub novice_topic: String,
    pub expert_topic: String,
    pub queries_topic: String,
    pub decisions_topic: String,
    /// Forced types, for bags whose channels have no schema (else the schema must match).
    pub observation_type: Option<MsgType>,
    pub novice_type: Option<MsgType>,
    pub expert_type: Option<MsgType>,
    /// JointState fields read as the vector, concatenated in this order.
    pub joint_fields: Vec<JointField>,
    /// How far a command may come after the observation it is matched to by time.
    pub match_tolerance_ns: u64,
}

impl Default for BagOptions {
    fn default() -> Self {
        BagOptions {
            observation_topic: "observation".into(),
            novice_topic: "novice/command".into(),
            expert_topic: "expert/command".into(),
            queries_topic: "queries".into(),
            decisions_topic: "decision".into(),
            observation_type: None,
            novice_type: None,
            expert_type: None,
            joint_fields: vec![JointField::Position],
            match_tolerance_ns: 50_000_000,
        }
    }
}

impl BagOptions {
    fn topic(&self, role: Role) -> &str {
        match role {
            Role::Observation => &self.observation_topic,
            Role::Novice => &self.novice_topic,
            Role::Expert => &self.expert_topic,
            Role::Queries => &self.queries_topic,
            Role::Decisions => &self.decisions_topic,
        }
    }

    fn forced_type(&self, role: Role) -> Option<MsgType> {
        match role {
            Role::Observation => self.observation_type,
            Role::Novice => self.novice_type,
            Role::Expert => self.expert_type,
            _ => None,
        }
    }
}

/// One observation or command read from a bag.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// The bag's log time (ns).
    pub log_time: u64,
    /// The header stamp (ns) when the type has a header and it is non-zero.
    pub stamp: Option<u64>,
    pub episode: Option<u32>,
    pub step: Option<u32>,
    pub model_version: Option<u64>,
    pub data: Vec<f64>,
}

/// Everything replay reads from one bag.
#[derive(Debug, Clone, Default)]
pub struct BagRoles {
    pub path: String,
    /// `(topic, type)` of every channel in the bag.
    pub topics: Vec<(String, String)>,
    /// The topic that played each role, if any.
    pub observation_topic: Option<String>,
    pub novice_topic: Option<String>,
    pub expert_topic: Option<String>,
    pub observations: Vec<Sample>,
    pub novice: Vec<Sample>,
    pub expert: Vec<Sample>,
    /// `(log_time, sample)` on the queries topic.
    pub queries: Vec<(u64, QueriedSample)>,
    /// `(log_time, decision)` on the decisions topic.
    pub decisions: Vec<(u64, Decision)>,
    /// Messages read in total (all topics).
    pub messages: usize,
    /// True when the file was cut off and only what came before the cut was read.
    pub truncated: bool,
    /// Non-fatal problems, one line each.
    pub warnings: Vec<String>,
}

/// A channel seen in the bag.
struct Chan {
    topic: String,
    schema: Option<(String, String)>, // (name, encoding)
    encoding: String,
}

/// Does channel topic `topic` answer to configured name `want`? 0: no, 2: exact, 1: namespaced.
fn topic_match(topic: &str, want: &str) -> u8 {
    let t = topic.trim_start_matches('/');
    let w = want.trim_start_matches('/');
    if t == w {
        2
    } else if !want.starts_with('/') && t.ends_with(&format!("/{w}")) {
        1
    } else {
        0
    }
}

/// The MCAP files of a bag argument: the file itself, or for a directory (rosbag2's layout,
/// `<name>_<i>.mcap` and `metadata.yaml`) its `.mcap` files in the order they were written
/// ([`record::bag_files`]).
fn bag_argument_files(path: &Path) -> Result<Vec<PathBuf>, BagError> {
    let p = path.display().to_string();
    let meta = std::fs::metadata(path).map_err(|source| BagError::Io {
        path: p.clone(),
        source,
    })?;
    if !meta.is_dir() {
        return Ok(vec![path.to_owned()]);
    }
    let files = record::bag_files(path).map_err(|e| match e {
        RecordError::Dir { source, .. } | RecordError::Io { source, .. } => BagError::Io {
            path: p.clone(),
            source,
        },
        other => BagError::Record {
            path: p.clone(),
            source: other,
        },
    })?;
    if files.is_empty() {
        return Err(BagError::NoFiles { path: p });
    }
    Ok(files)
}

/// Reads a bag argument: one MCAP file, or a rosbag2 directory whose files are read in order and
/// merged into one bag (its split files continue one another).
pub fn read_roles(path: &Path, opts: &BagOptions) -> Result<BagRoles, BagError> {
    let files = bag_argument_files(path)?;
    let mut merged: Option<BagRoles> = None;
    for f in &files {
        let p = f.display().to_string();
        let buf = std::fs::read(f).map_err(|source| BagError::Io {
            path: p.clone(),
            source,
        })?;
        let b = read_roles_bytes(&p, &buf, opts)?;
        merged = Some(match merged {
            None => b,
            Some(mut m) => {
                m.observations.extend(b.observations);
                m.novice.extend(b.novice);
                m.expert.extend(b.expert);
                m.queries.extend(b.queries);
                m.decisions.extend(b.decisions);
                m.messages += b.messages;
                m.truncated |= b.truncated;
                m.warnings.extend(b.warnings);
                m.topics.extend(b.topics);
                m.topics.sort();
                m.topics.dedup();
                m.observation_topic = m.observation_topic.or(b.observation_topic);
                m.novice_topic = m.novice_topic.or(b.novice_topic);
                m.expert_topic = m.expert_topic.or(b.expert_topic);
                m
            }
        });
    }
    let mut m = merged.ok_or_else(|| BagError::NoFiles {
        path: path.display().to_string(),
    })?;
    m.path = path.display().to_string();
    Ok(m)
}

/// Reads one MCAP file already in memory; `path` names it in errors. The file is walked by
/// [`record::scan_bytes`] (every complete record, chunk CRCs checked, a cut-off end tolerated).
pub fn read_roles_bytes(path: &str, buf: &[u8], opts: &BagOptions) -> Result<BagRoles, BagError> {
    let path_s = path.to_owned();
    if buf.is_empty() {
        return Err(BagError::EmptyFile { path: path_s });
    }
    let scan = record::scan_bytes(buf, false).map_err(|_| BagError::NotMcap {
        path: path_s.clone(),
    })?;
    let messages = scan.messages.len();
    // A walk stopped by damage does not reach the data end; the file's own end tells a damaged
    // file (an error) from one cut off by a crash (read up to the cut).
    let ends_with_magic = buf.len() >= 2 * mcap::MAGIC.len() && buf.ends_with(mcap::MAGIC);
    let mut truncated = false;
    let mut warnings = Vec::new();
    match (scan.state, &scan.damage) {
        (FileState::Complete, _) => {}
        (FileState::BadChunk { .. }, Some(Damage::MissingSchema { topic, schema_id })) => {
            return Err(BagError::MissingSchema {
                path: path_s,
                topic: topic.clone(),
                schema_id: *schema_id,
            })
        }
        (FileState::BadChunk { offset }, damage) if ends_with_magic => {
            return Err(BagError::Corrupt {
                path: path_s,
                messages,
                detail: format!(
                    "bad record at byte {offset}: {}",
                    damage.as_ref().map(|d| d.to_string()).unwrap_or_default()
                ),
            })
        }
        (FileState::BadChunk { offset }, damage) => {
            truncated = true;
            warnings.push(format!(
                "{path_s}: file is cut off (no end magic): read {messages} messages before the cut (bad record at byte {offset}: {})",
                damage.as_ref().map(|d| d.to_string()).unwrap_or_default()
            ));
        }
        (FileState::CutOff, _) => {
            truncated = true;
            warnings.push(format!(
                "{path_s}: file is cut off (no end magic): read {messages} messages before the cut"
            ));
        }
    }
    if messages == 0 {
        return Err(BagError::NoMessages { path: path_s });
    }

    // The channels that carry messages, and the messages of those that could play a role.
    let mut chans: HashMap<u16, Chan> = HashMap::new();
    let mut kept: HashMap<u16, Vec<(u64, &[u8])>> = HashMap::new();
    for (h, data) in &scan.messages {
        let id = h.channel_id;
        if let std::collections::hash_map::Entry::Vacant(e) = chans.entry(id) {
            // scan_bytes admits no message without its channel, nor a channel without its schema.
            let Some(c) = scan.channels.get(&id) else {
                continue;
            };
            e.insert(Chan {
                topic: c.topic.clone(),
                schema: scan
                    .schemas
                    .get(&c.schema_id)
                    .filter(|_| c.schema_id != 0)
                    .map(|s| (s.name.clone(), s.encoding.clone())),
                encoding: c.message_encoding.clone(),
            });
        }
        let topic = chans.get(&id).map(|c| c.topic.as_str()).unwrap_or("");
        if Role::ALL
            .iter()
            .any(|r| topic_match(topic, opts.topic(*r)) > 0)
        {
            kept.entry(id).or_default().push((h.log_time, data));
        }
    }

    let mut topics: Vec<(String, String)> = chans
        .values()
        .map(|c| {
            (
                c.topic.clone(),
                c.schema.as_ref().map(|s| s.0.clone()).unwrap_or_default(),
            )
        })
        .collect();
    topics.sort();
    topics.dedup();

    let mut out = BagRoles {
        path: path_s.clone(),
        topics: topics.clone(),
        messages,
        truncated,
        warnings,
        ..Default::default()
    };

    // Pass 2: resolve each role to one topic, check its type, decode.
    for role in Role::ALL {
        let want = opts.topic(role);
        let mut best = 0u8;
        let mut cands: Vec<&str> = Vec::new();
        for c in chans.values() {
            let m = topic_match(&c.topic, want);
            if m > best {
                best = m;
                cands.clear();
            }
            if m == best && m > 0 && !cands.contains(&c.topic.as_str()) {
                cands.push(&c.topic);
            }
        }
        if cands.is_empty() {
            continue;
        }
        if cands.len() > 1 {
            cands.sort();
            return Err(BagError::Ambiguous {
                path: path_s,
                role: role.as_str(),
                topic: want.to_owned(),
                candidates: cands.join(", "),
            });
        }
        let topic = cands[0].to_owned();
        let mut ids: Vec<u16> = chans
            .iter()
            .filter(|(_, c)| c.topic == topic)
            .map(|(id, _)| *id)
            .collect();
        ids.sort_unstable();
        let mut ty: Option<MsgType> = None;
        for id in &ids {
            let c = &chans[id];
            let t = channel_type(&path_s, role, c, opts.forced_type(role))?;
            ty = Some(t);
        }
        let Some(ty) = ty else { continue };
        // Messages of this topic in log order (channels interleaved by time, stable).
        let mut msgs: Vec<(u64, &[u8])> = ids
            .iter()
            .filter_map(|id| kept.get(id))
            .flat_map(|v| v.iter().copied())
            .collect();
        msgs.sort_by_key(|m| m.0);
        let decoded = decode_role(&path_s, &topic, role, ty, &msgs, opts, &mut out)?;
        match role {
            Role::Observation => {
                out.observations = decoded;
                out.observation_topic = Some(topic);
            }
            Role::Novice => {
                out.novice = decoded;
                out.novice_topic = Some(topic);
            }
            Role::Expert => {
                out.expert = decoded;
                out.expert_topic = Some(topic);
            }
            Role::Queries | Role::Decisions => {}
        }
    }
    if out.observations.is_empty() && out.queries.is_empty() {
        let available: Vec<String> = topics.iter().map(|(t, ty)| format!("{t} [{ty}]")).collect();
        return Err(BagError::NoTopic {
            path: path_s,
            role: "observation",
            topic: format!(
                "{}' or queries topic '{}",
                opts.observation_topic, opts.queries_topic
            ),
            available: available.join(", "),
        });
    }
    Ok(out)
}

fn channel_type(
    path: &str,
    role: Role,
    c: &Chan,
    forced: Option<MsgType>,
) -> Result<MsgType, BagError> {
    if c.encoding != "cdr" {
        return Err(BagError::Encoding {
            path: path.to_owned(),
            topic: c.topic.clone(),
            encoding: c.encoding.clone(),
        });
    }
    let accepted = || {
        role.accepted()
            .iter()
            .map(|t| t.name())
            .collect::<Vec<_>>()
            .join(", ")
    };
    match (&c.schema, forced) {
        (None, None) => Err(BagError::NoSchema {
            path: path.to_owned(),
            topic: c.topic.clone(),
            role: role.as_str(),
        }),
        (None, Some(t)) => {
            if role.accepted().contains(&t) {
                Ok(t)
            } else {
                Err(BagError::UnknownType {
                    path: path.to_owned(),
                    topic: c.topic.clone(),
                    role: role.as_str(),
                    found: t.name().to_owned(),
                    accepted: accepted(),
                })
            }
        }
        (Some((name, enc)), forced) => {
            if enc != "ros2msg" && enc != "ros2idl" {
                return Err(BagError::SchemaEncoding {
                    path: path.to_owned(),
                    topic: c.topic.clone(),
                    encoding: enc.clone(),
                });
            }
            let t = MsgType::parse(name).filter(|t| role.accepted().contains(t));
            let Some(t) = t else {
                return Err(BagError::UnknownType {
                    path: path.to_owned(),
                    topic: c.topic.clone(),
                    role: role.as_str(),
                    found: name.clone(),
                    accepted: accepted(),
                });
            };
            if let Some(f) = forced {
                if f != t {
                    return Err(BagError::TypeMismatch {
                        path: path.to_owned(),
                        topic: c.topic.clone(),
                        found: name.clone(),
                        expected: f.name().to_owned(),
                    });
                }
            }
            Ok(t)
        }
    }
}

fn joint_vector(js: &JointState, fields: &[JointField]) -> Vec<f64> {
    let mut v = Vec::new();
    for f in fields {
        match f {
            JointField::Position => v.extend_from_slice(&js.position),
            JointField::Velocity => v.extend_from_slice(&js.velocity),
            JointField::Effort => v.extend_from_slice(&js.effort),
        }
    }
    v
}

pub(super) fn nonzero(ns: u64) -> Option<u64> {
    (ns != 0).then_some(ns)
}

/// Decodes the messages of one role; observation/command samples are returned, queries and
/// decisions are stored in `out` directly.
fn decode_role(
    path: &str,
    topic: &str,
    role: Role,
    ty: MsgType,
    msgs: &[(u64, &[u8])],
    opts: &BagOptions,
    out: &mut BagRoles,
) -> Result<Vec<Sample>, BagError> {
    let mut samples = Vec::with_capacity(msgs.len());
    let mut bad = 0usize;
    let mut first_err: Option<String> = None;
    for &(log_time, data) in msgs {
        let r: Result<Option<Sample>, CdrError> = match ty {
            MsgType::Observation => decode::<Observation>(data).map(|m| {
                Some(Sample {
                    log_time,
                    stamp: nonzero(m.header.stamp.as_nanos()),
                    episode: Some(m.episode),
                    step: Some(m.step),
                    model_version: None,
                    data: m.data,
                })
            }),
            MsgType::Command => decode::<Command>(data).map(|m| {
                Some(Sample {
                    log_time,
                    stamp: nonzero(m.header.stamp.as_nanos()),
                    episode: Some(m.episode),
                    step: Some(m.step),
                    model_version: Some(m.model_version),
                    data: m.data,
                })
            }),
            MsgType::Float64MultiArray => decode::<Float64MultiArray>(data).map(|m| {
                Some(Sample {
                    log_time,
                    stamp: None,
                    episode: None,
                    step: None,
                    model_version: None,
                    data: m.data,
                })
            }),
            MsgType::JointState => decode::<JointState>(data).map(|m| {
                Some(Sample {
                    log_time,
                    stamp: nonzero(m.header.stamp.as_nanos()),
                    episode: None,
                    step: None,
                    model_version: None,
                    data: joint_vector(&m, &opts.joint_fields),
                })
            }),
            MsgType::QueriedSample => decode::<QueriedSample>(data).map(|m| {
                out.queries.push((log_time, m));
                None
            }),
            MsgType::Decision => decode::<Decision>(data).map(|m| {
                out.decisions.push((log_time, m));
                None
            }),
        };
        match r {
            Ok(Some(s)) => samples.push(s),
            Ok(None) => {}
            Err(e) => {
                bad += 1;
                if first_err.is_none() {
                    first_err = Some(e.to_string());
                }
            }
        }
    }
    if bad > 0 {
        let detail = first_err.unwrap_or_default();
        if bad == msgs.len() {
            return Err(BagError::Undecodable {
                path: path.to_owned(),
                topic: topic.to_owned(),
                ty: ty.name().to_owned(),
                detail,
            });
        }
        out.warnings.push(format!(
            "{path}: skipped {bad} of {} messages on '{topic}' ({}) that did not decode: {detail}",
            msgs.len(),
            role.as_str()
        ));
    }
    Ok(samples)
}
