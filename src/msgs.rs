//! Rust mirrors of the project's ROS 2 messages (`msg/`) and of the few standard ones it uses.
//!
//! Each struct serialises with serde to the same CDR layout as the `.msg` file it mirrors, field
//! for field and in order. `RosMessage::FIELDS` lists the `.msg` fields, and the tests below parse
//! `msg/msg/*.msg` and fail if a file and its struct drift apart. The `.msg` texts themselves are
//! embedded (`DEFINITION`) so that MCAP schemas are exactly these files.
//!
//! No ROS client types appear here: the recorder, the replay tool and the node all share them.

use serde::{de::DeserializeOwned, Deserialize, Serialize};

/// Size limits of decoded messages (docs/ARCHITECTURE.md, "Message size limits"). Far above
/// what a robot sends (the Reacher: 10 observations, 2 actions; a humanoid: a few hundred), far
/// below what hurts the node: a sequence or string above its limit fails to decode (the node
/// counts a malformed message) after at most `limit` elements were read, however long the
/// sequence says it is.
pub mod limits {
    /// Elements of any sequence (`float64[]` data, `string[]`, `KeyValue[]`, ...) but
    /// `PolicyUpdate.model`: 65 536 float64 are 512 KiB.
    pub const MAX_SEQUENCE_LEN: usize = 65_536;
    /// Bytes of any string.
    pub const MAX_STRING_BYTES: usize = 65_536;
    /// Bytes of `PolicyUpdate.model` (a serialised novice + predictor; the Reacher's are
    /// tens of KiB, a 256-point sparse GP about 1 MiB).
    pub const MAX_MODEL_BYTES: usize = 16 << 20;
    /// The largest DDS sample a node reassembles when it subscribes to no PolicyUpdate:
    /// a message of one full-length float64 sequence (512 KiB) plus headroom.
    pub const MAX_SAMPLE_BYTES: usize = 1 << 20;
    /// The largest DDS sample for a node that subscribes to `novice/policy`: the largest
    /// model plus its two strings (frame_id, format) at their limit.
    pub const MAX_POLICY_SAMPLE_BYTES: usize = MAX_MODEL_BYTES + (256 << 10);

    // Each DDS limit fits the largest message it must let through (checked at compile time).
    const _: () = assert!(MAX_POLICY_SAMPLE_BYTES > MAX_MODEL_BYTES + 2 * MAX_STRING_BYTES);
    const _: () = assert!(MAX_SAMPLE_BYTES > 8 * MAX_SEQUENCE_LEN + 2 * MAX_STRING_BYTES);
}

/// serde `deserialize_with` helpers that enforce [`limits`] while decoding, before the
/// oversized part is allocated. cdr-encoding's `SeqAccess` gives no size hint, so a sequence is
/// refused when its `limit + 1`-th element arrives (at most `limit` were kept); a string is
/// refused from its length, before it is copied.
mod bounded {
    use std::{fmt, marker::PhantomData};

    use serde::de::{Deserialize, Deserializer, Error, SeqAccess, Visitor};

    use super::limits::{MAX_MODEL_BYTES, MAX_SEQUENCE_LEN, MAX_STRING_BYTES};

    struct SeqVisitor<T>(usize, PhantomData<T>);

    impl<'de, T: Deserialize<'de>> Visitor<'de> for SeqVisitor<T> {
        type Value = Vec<T>;

        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            write!(f, "a sequence of at most {} elements", self.0)
        }

        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<T>, A::Error> {
            let limit = self.0;
            if let Some(n) = seq.size_hint() {
                if n > limit {
                    return Err(A::Error::invalid_length(n, &self));
                }
            }
            // Grows as elements arrive: a sequence's announced length allocates nothing.
            let mut out = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(limit));
            while let Some(x) = seq.next_element()? {
                if out.len() == limit {
                    return Err(A::Error::invalid_length(limit + 1, &self));
                }
                out.push(x);
            }
            Ok(out)
        }
    }

    fn seq_at_most<'de, D: Deserializer<'de>, T: Deserialize<'de>>(
        d: D,
        limit: usize,
    ) -> Result<Vec<T>, D::Error> {
        d.deserialize_seq(SeqVisitor(limit, PhantomData))
    }

    /// A sequence of at most [`MAX_SEQUENCE_LEN`] elements.
    pub fn vec<'de, D: Deserializer<'de>, T: Deserialize<'de>>(d: D) -> Result<Vec<T>, D::Error> {
        seq_at_most(d, MAX_SEQUENCE_LEN)
    }

    /// `PolicyUpdate.model`: at most [`MAX_MODEL_BYTES`].
    pub fn model_bytes<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
        seq_at_most(d, MAX_MODEL_BYTES)
    }

    struct StringVisitor;

    impl StringVisitor {
        fn check<E: Error>(&self, len: usize) -> Result<(), E> {
            if len > MAX_STRING_BYTES {
                Err(E::invalid_length(len, self))
            } else {
                Ok(())
            }
        }
    }

    impl<'de> Visitor<'de> for StringVisitor {
        type Value = String;

        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            write!(f, "a string of at most {MAX_STRING_BYTES} bytes")
        }

        fn visit_str<E: Error>(self, v: &str) -> Result<String, E> {
            self.check(v.len())?;
            Ok(v.to_owned())
        }

        fn visit_string<E: Error>(self, v: String) -> Result<String, E> {
            self.check(v.len())?;
            Ok(v)
        }
    }

    /// A string of at most [`MAX_STRING_BYTES`].
    pub fn string<'de, D: Deserializer<'de>>(d: D) -> Result<String, D::Error> {
        d.deserialize_string(StringVisitor)
    }
}

mod standard;
pub use standard::{Bool, Float64, TriggerRequest, TriggerResponse, Twist, TwistStamped, Vector3};

/// A ROS 2 message type: its name, its `.msg` definition and its fields.
pub trait RosMessage: Serialize + DeserializeOwned + Default + Clone + Send + 'static {
    /// Interface package, e.g. `bagger_msgs`.
    const PACKAGE: &'static str;
    /// Message name, e.g. `Observation`.
    const NAME: &'static str;
    /// The `.msg` text.
    const DEFINITION: &'static str;
    /// `(ros type, field name)` of every field, in order (constants excluded).
    const FIELDS: &'static [(&'static str, &'static str)];
    /// Message types this one refers to, each once, as `package/Name` (no `msg/`), depth first.
    const DEPENDENCIES: &'static [&'static str];

    /// `package/msg/Name`, the name rosbag2 and MCAP use.
    fn type_name() -> String {
        format!("{}/msg/{}", Self::PACKAGE, Self::NAME)
    }
}

/// builtin_interfaces/Time.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch (negative seconds are clamped to zero).
    pub fn as_nanos(&self) -> u64 {
        (self.sec.max(0) as u64) * 1_000_000_000 + self.nanosec as u64
    }

    pub fn from_nanos(ns: u64) -> Self {
        Time {
            sec: (ns / 1_000_000_000).min(i32::MAX as u64) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// Wall-clock time now.
    pub fn now() -> Self {
        let ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        Self::from_nanos(ns)
    }
}

/// std_msgs/Header.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    #[serde(deserialize_with = "bounded::string")]
    pub frame_id: String,
}

impl Header {
    pub fn now(frame_id: &str) -> Self {
        Header {
            stamp: Time::now(),
            frame_id: frame_id.to_owned(),
        }
    }
}

const HEADER_DEF: &str = "\
# Standard metadata for higher-level stamped data types.
builtin_interfaces/Time stamp
string frame_id
";
const TIME_DEF: &str = "\
int32 sec
uint32 nanosec
";

/// The `.msg` text of a dependency named as in `DEPENDENCIES`, for MCAP schemas.
pub fn dependency_definition(name: &str) -> Option<&'static str> {
    match name {
        "std_msgs/Header" => Some(HEADER_DEF),
        "builtin_interfaces/Time" => Some(TIME_DEF),
        "std_msgs/MultiArrayLayout" => Some(MULTI_ARRAY_LAYOUT_DEF),
        "std_msgs/MultiArrayDimension" => Some(MULTI_ARRAY_DIMENSION_DEF),
        "diagnostic_msgs/DiagnosticStatus" => Some(DIAGNOSTIC_STATUS_DEF),
        "diagnostic_msgs/KeyValue" => Some(KEY_VALUE_DEF),
        "geometry_msgs/Vector3" => Some(standard::VECTOR3_DEF),
        "geometry_msgs/Twist" => Some(standard::TWIST_DEF),
        "bagger_msgs/QueriedSample" => Some(QueriedSample::DEFINITION),
        _ => None,
    }
}

const HEADER_DEPS: &[&str] = &["std_msgs/Header", "builtin_interfaces/Time"];

macro_rules! bagger_msg {
    ($ty:ident, $file:literal, [$(($rt:literal, $f:literal)),* $(,)?]) => {
        bagger_msg!($ty, $file, HEADER_DEPS, [$(($rt, $f)),*]);
    };
    ($ty:ident, $file:literal, $deps:expr, [$(($rt:literal, $f:literal)),* $(,)?]) => {
        impl RosMessage for $ty {
            const PACKAGE: &'static str = "bagger_msgs";
            const NAME: &'static str = stringify!($ty);
            const DEFINITION: &'static str = include_str!(concat!("../msg/msg/", $file));
            const FIELDS: &'static [(&'static str, &'static str)] = &[$(($rt, $f)),*];
            const DEPENDENCIES: &'static [&'static str] = $deps;
        }
    };
}

/// bagger_msgs/Observation: what the robot senses at one control step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    pub header: Header,
    pub episode: u32,
    pub step: u32,
    #[serde(deserialize_with = "bounded::vec")]
    pub data: Vec<f64>,
}
bagger_msg!(
    Observation,
    "Observation.msg",
    [
        ("std_msgs/Header", "header"),
        ("uint32", "episode"),
        ("uint32", "step"),
        ("float64[]", "data"),
    ]
);

/// bagger_msgs/Command: an action for one control step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Command {
    pub header: Header,
    pub episode: u32,
    pub step: u32,
    pub model_version: u64,
    #[serde(deserialize_with = "bounded::vec")]
    pub data: Vec<f64>,
}
bagger_msg!(
    Command,
    "Command.msg",
    [
        ("std_msgs/Header", "header"),
        ("uint32", "episode"),
        ("uint32", "step"),
        ("uint64", "model_version"),
        ("float64[]", "data"),
    ]
);

/// Who acted, as carried in `Decision::source`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Source {
    Novice,
    Expert,
    Fallback,
    /// No command was sent: the observation was refused (a duplicate, a stale or implausible
    /// step, an unknown episode); the Decision's reason says which.
    Refused,
}

impl Source {
    pub const fn code(self) -> u8 {
        match self {
            Source::Novice => Decision::SOURCE_NOVICE,
            Source::Expert => Decision::SOURCE_EXPERT,
            Source::Fallback => Decision::SOURCE_FALLBACK,
            Source::Refused => Decision::SOURCE_REFUSED,
        }
    }

    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            Decision::SOURCE_NOVICE => Some(Source::Novice),
            Decision::SOURCE_EXPERT => Some(Source::Expert),
            Decision::SOURCE_FALLBACK => Some(Source::Fallback),
            Decision::SOURCE_REFUSED => Some(Source::Refused),
            _ => None,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Source::Novice => "NOVICE",
            Source::Expert => "EXPERT",
            Source::Fallback => "FALLBACK",
            Source::Refused => "REFUSED",
        }
    }
}

/// bagger_msgs/Decision: who acted at one control step, and why.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    pub header: Header,
    pub episode: u32,
    pub step: u32,
    pub source: u8,
    pub mu: f64,
    pub sigma: f64,
    pub ucb: f64,
    pub tau: f64,
    #[serde(deserialize_with = "bounded::string")]
    pub reason: String,
    pub query: bool,
    pub model_version: u64,
}
impl Decision {
    pub const SOURCE_NOVICE: u8 = 0;
    pub const SOURCE_EXPERT: u8 = 1;
    pub const SOURCE_FALLBACK: u8 = 2;
    pub const SOURCE_REFUSED: u8 = 3;
}
bagger_msg!(
    Decision,
    "Decision.msg",
    [
        ("std_msgs/Header", "header"),
        ("uint32", "episode"),
        ("uint32", "step"),
        ("uint8", "source"),
        ("float64", "mu"),
        ("float64", "sigma"),
        ("float64", "ucb"),
        ("float64", "tau"),
        ("string", "reason"),
        ("bool", "query"),
        ("uint64", "model_version"),
    ]
);

/// bagger_msgs/EpisodeEvent: an episode starts or ends.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeEvent {
    pub header: Header,
    pub kind: u8,
    pub episode: u32,
    pub episode_return: f64,
    pub length: u32,
}
impl EpisodeEvent {
    pub const START: u8 = 0;
    pub const END: u8 = 1;
}
bagger_msg!(
    EpisodeEvent,
    "EpisodeEvent.msg",
    [
        ("std_msgs/Header", "header"),
        ("uint8", "kind"),
        ("uint32", "episode"),
        ("float64", "episode_return"),
        ("uint32", "length"),
    ]
);

/// bagger_msgs/ArbiterStatus: the arbiter's model and data set, latched.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ArbiterStatus {
    pub header: Header,
    pub model_version: u64,
    pub last_episode_processed: i64,
    pub dataset_size: u64,
    pub queries_total: u64,
    pub last_retrain_s: f64,
    #[serde(deserialize_with = "bounded::string")]
    pub gate: String,
    #[serde(deserialize_with = "bounded::string")]
    pub predictor: String,
    pub recording_ok: bool,
    pub labels_unrecorded: u64,
    pub observations_refused: u64,
}
bagger_msg!(
    ArbiterStatus,
    "ArbiterStatus.msg",
    [
        ("std_msgs/Header", "header"),
        ("uint64", "model_version"),
        ("int64", "last_episode_processed"),
        ("uint64", "dataset_size"),
        ("uint64", "queries_total"),
        ("float64", "last_retrain_s"),
        ("string", "gate"),
        ("string", "predictor"),
        ("bool", "recording_ok"),
        ("uint64", "labels_unrecorded"),
        ("uint64", "observations_refused"),
    ]
);

/// bagger_msgs/PolicyUpdate: a trained novice for `bagger novice`, latched.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PolicyUpdate {
    pub header: Header,
    pub model_version: u64,
    #[serde(deserialize_with = "bounded::string")]
    pub format: String,
    #[serde(deserialize_with = "bounded::model_bytes")]
    pub model: Vec<u8>,
}
impl PolicyUpdate {
    pub const FORMAT_SAFETENSORS_V1: &'static str = "bagger-safetensors-v1";
}
bagger_msg!(
    PolicyUpdate,
    "PolicyUpdate.msg",
    [
        ("std_msgs/Header", "header"),
        ("uint64", "model_version"),
        ("string", "format"),
        ("uint8[]", "model"),
    ]
);

/// bagger_msgs/QueriedSample: one (state, expert action) pair of the training set D.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct QueriedSample {
    pub header: Header,
    pub episode: u32,
    pub step: u32,
    pub model_version: u64,
    #[serde(deserialize_with = "bounded::vec")]
    pub observation: Vec<f64>,
    #[serde(deserialize_with = "bounded::vec")]
    pub expert_action: Vec<f64>,
    #[serde(deserialize_with = "bounded::vec")]
    pub novice_action: Vec<f64>,
    pub mu: f64,
    pub sigma: f64,
}
bagger_msg!(
    QueriedSample,
    "QueriedSample.msg",
    [
        ("std_msgs/Header", "header"),
        ("uint32", "episode"),
        ("uint32", "step"),
        ("uint64", "model_version"),
        ("float64[]", "observation"),
        ("float64[]", "expert_action"),
        ("float64[]", "novice_action"),
        ("float64", "mu"),
        ("float64", "sigma"),
    ]
);

/// bagger_msgs/ExpertRequest: the arbiter asks the expert for its action in one state
/// (`expert_mode: on_demand`); the expert answers with a [`Command`] of the same (episode, step).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ExpertRequest {
    pub header: Header,
    pub episode: u32,
    pub step: u32,
    #[serde(deserialize_with = "bounded::vec")]
    pub data: Vec<f64>,
    /// [`ExpertRequest::REASON_QUERY`] or [`ExpertRequest::REASON_LABEL`].
    #[serde(deserialize_with = "bounded::string")]
    pub reason: String,
    /// The robot asking (its arbiter's `robot_name`): the fleet's allocator ranks by these.
    #[serde(deserialize_with = "bounded::string")]
    pub robot: String,
    /// The gate's `mu + k sigma` (NaN where it made no estimate).
    pub ucb: f64,
    pub tau: f64,
    pub sigma: f64,
    /// SafeDAgger's P(unsafe); NaN when unknown.
    pub risk: f64,
    /// The state violates a constraint (NaN or outside its limits, or flagged unsafe).
    pub constraint: bool,
}
impl ExpertRequest {
    /// The expert's action goes to the robot (and is a query when the gate says so).
    pub const REASON_QUERY: &'static str = "query";
    /// The novice acts; the expert's action is a training label only (DAgger).
    pub const REASON_LABEL: &'static str = "label";
}
bagger_msg!(
    ExpertRequest,
    "ExpertRequest.msg",
    [
        ("std_msgs/Header", "header"),
        ("uint32", "episode"),
        ("uint32", "step"),
        ("float64[]", "data"),
        ("string", "reason"),
        ("string", "robot"),
        ("float64", "ucb"),
        ("float64", "tau"),
        ("float64", "sigma"),
        ("float64", "risk"),
        ("bool", "constraint"),
    ]
);

/// bagger_msgs/ExpertDeferral: the fleet's expert allocator cannot serve the request for
/// `(episode, step)` now; sent on `<robot>/expert/deferred`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ExpertDeferral {
    pub header: Header,
    pub episode: u32,
    pub step: u32,
    #[serde(deserialize_with = "bounded::string")]
    pub reason: String,
}
impl ExpertDeferral {
    /// Every expert is busy with another robot.
    pub const REASON_NO_EXPERT_FREE: &'static str = "no_expert_free";
}
bagger_msg!(
    ExpertDeferral,
    "ExpertDeferral.msg",
    [
        ("std_msgs/Header", "header"),
        ("uint32", "episode"),
        ("uint32", "step"),
        ("string", "reason"),
    ]
);

/// bagger_msgs/Handover: who is in control of the robot, and why; latched on
/// `arbiter/handover`, published when it changes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Handover {
    pub header: Header,
    pub episode: u32,
    pub step: u32,
    pub in_control: u8,
    #[serde(deserialize_with = "bounded::string")]
    pub reason: String,
    pub ucb: f64,
    pub tau: f64,
}
impl Handover {
    pub const IN_CONTROL_NOVICE: u8 = 0;
    pub const IN_CONTROL_EXPERT: u8 = 1;
    pub const IN_CONTROL_SAFE: u8 = 2;

    /// Who is in control when `source` acted (a refused observation changes nothing: `None`).
    pub fn in_control_of(source: Source) -> Option<u8> {
        match source {
            Source::Novice => Some(Handover::IN_CONTROL_NOVICE),
            Source::Expert => Some(Handover::IN_CONTROL_EXPERT),
            Source::Fallback => Some(Handover::IN_CONTROL_SAFE),
            Source::Refused => None,
        }
    }
}
bagger_msg!(
    Handover,
    "Handover.msg",
    [
        ("std_msgs/Header", "header"),
        ("uint32", "episode"),
        ("uint32", "step"),
        ("uint8", "in_control"),
        ("string", "reason"),
        ("float64", "ucb"),
        ("float64", "tau"),
    ]
);

// ---- The fleet (issue 15): robots' arbiters and the fleet's learner ----

const FLEET_QUERY_DEPS: &[&str] = &[
    "std_msgs/Header",
    "builtin_interfaces/Time",
    "bagger_msgs/QueriedSample",
];

/// bagger_msgs/FleetQuery: one robot's durable query, for the fleet's learner.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FleetQuery {
    pub header: Header,
    #[serde(deserialize_with = "bounded::string")]
    pub robot: String,
    pub seq: u64,
    pub sample: QueriedSample,
}
bagger_msg!(
    FleetQuery,
    "FleetQuery.msg",
    FLEET_QUERY_DEPS,
    [
        ("std_msgs/Header", "header"),
        ("string", "robot"),
        ("uint64", "seq"),
        ("bagger_msgs/QueriedSample", "sample"),
    ]
);

/// bagger_msgs/FleetProgress: a robot's arbiter processed an episode END.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FleetProgress {
    pub header: Header,
    #[serde(deserialize_with = "bounded::string")]
    pub robot: String,
    pub episode: u32,
    pub last_seq: u64,
    pub episode_return: f64,
    pub length: u32,
    pub queries: u32,
    pub expert_steps: u32,
    pub idle_steps: u32,
}
bagger_msg!(
    FleetProgress,
    "FleetProgress.msg",
    [
        ("std_msgs/Header", "header"),
        ("string", "robot"),
        ("uint32", "episode"),
        ("uint64", "last_seq"),
        ("float64", "episode_return"),
        ("uint32", "length"),
        ("uint32", "queries"),
        ("uint32", "expert_steps"),
        ("uint32", "idle_steps"),
    ]
);

/// bagger_msgs/FleetAck: what is durable in the learner's bag, and its last round.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FleetAck {
    pub header: Header,
    #[serde(deserialize_with = "bounded::vec")]
    pub robots: Vec<String>,
    #[serde(deserialize_with = "bounded::vec")]
    pub acked_seq: Vec<u64>,
    pub round_done: i64,
    pub model_version: u64,
    pub dataset_size: u64,
}
impl FleetAck {
    /// The highest seq of `robot` the learner holds (0: none).
    pub fn acked(&self, robot: &str) -> u64 {
        self.robots
            .iter()
            .zip(&self.acked_seq)
            .find(|(r, _)| r.as_str() == robot)
            .map_or(0, |(_, s)| *s)
    }
}
bagger_msg!(
    FleetAck,
    "FleetAck.msg",
    [
        ("std_msgs/Header", "header"),
        ("string[]", "robots"),
        ("uint64[]", "acked_seq"),
        ("int64", "round_done"),
        ("uint64", "model_version"),
        ("uint64", "dataset_size"),
    ]
);

/// bagger_msgs/FleetModel: the fleet learner's model, latched.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FleetModel {
    pub header: Header,
    pub model_version: u64,
    pub round: i64,
    pub dataset_size: u64,
    pub k: f64,
    #[serde(deserialize_with = "bounded::string")]
    pub format: String,
    #[serde(deserialize_with = "bounded::model_bytes")]
    pub model: Vec<u8>,
}
impl FleetModel {
    /// `core::model::Model::to_bytes`.
    pub const FORMAT_MODEL_V1: &'static str = "bagger-model-v1";
}
bagger_msg!(
    FleetModel,
    "FleetModel.msg",
    [
        ("std_msgs/Header", "header"),
        ("uint64", "model_version"),
        ("int64", "round"),
        ("uint64", "dataset_size"),
        ("float64", "k"),
        ("string", "format"),
        ("uint8[]", "model"),
    ]
);

// ---- Standard messages other people's robots publish, and /diagnostics ----

const MULTI_ARRAY_DIMENSION_DEF: &str = "\
string label
uint32 size
uint32 stride
";
const MULTI_ARRAY_LAYOUT_DEF: &str = "\
MultiArrayDimension[] dim
uint32 data_offset
";

/// std_msgs/MultiArrayDimension.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MultiArrayDimension {
    #[serde(deserialize_with = "bounded::string")]
    pub label: String,
    pub size: u32,
    pub stride: u32,
}

/// std_msgs/MultiArrayLayout.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MultiArrayLayout {
    #[serde(deserialize_with = "bounded::vec")]
    pub dim: Vec<MultiArrayDimension>,
    pub data_offset: u32,
}

/// std_msgs/Float64MultiArray.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Float64MultiArray {
    pub layout: MultiArrayLayout,
    #[serde(deserialize_with = "bounded::vec")]
    pub data: Vec<f64>,
}
impl RosMessage for Float64MultiArray {
    const PACKAGE: &'static str = "std_msgs";
    const NAME: &'static str = "Float64MultiArray";
    const DEFINITION: &'static str = "\
MultiArrayLayout  layout
float64[]         data
";
    const FIELDS: &'static [(&'static str, &'static str)] = &[
        ("std_msgs/MultiArrayLayout", "layout"),
        ("float64[]", "data"),
    ];
    const DEPENDENCIES: &'static [&'static str] =
        &["std_msgs/MultiArrayLayout", "std_msgs/MultiArrayDimension"];
}

/// sensor_msgs/JointState.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    pub header: Header,
    #[serde(deserialize_with = "bounded::vec")]
    pub name: Vec<String>,
    #[serde(deserialize_with = "bounded::vec")]
    pub position: Vec<f64>,
    #[serde(deserialize_with = "bounded::vec")]
    pub velocity: Vec<f64>,
    #[serde(deserialize_with = "bounded::vec")]
    pub effort: Vec<f64>,
}
impl RosMessage for JointState {
    const PACKAGE: &'static str = "sensor_msgs";
    const NAME: &'static str = "JointState";
    const DEFINITION: &'static str = "\
std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
";
    const FIELDS: &'static [(&'static str, &'static str)] = &[
        ("std_msgs/Header", "header"),
        ("string[]", "name"),
        ("float64[]", "position"),
        ("float64[]", "velocity"),
        ("float64[]", "effort"),
    ];
    const DEPENDENCIES: &'static [&'static str] = HEADER_DEPS;
}

const KEY_VALUE_DEF: &str = "\
string key
string value
";
const DIAGNOSTIC_STATUS_DEF: &str = "\
byte OK=0
byte WARN=1
byte ERROR=2
byte STALE=3
byte level
string name
string message
string hardware_id
KeyValue[] values
";

/// diagnostic_msgs/KeyValue.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct KeyValue {
    #[serde(deserialize_with = "bounded::string")]
    pub key: String,
    #[serde(deserialize_with = "bounded::string")]
    pub value: String,
}

/// diagnostic_msgs/DiagnosticStatus.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    pub level: u8,
    #[serde(deserialize_with = "bounded::string")]
    pub name: String,
    #[serde(deserialize_with = "bounded::string")]
    pub message: String,
    #[serde(deserialize_with = "bounded::string")]
    pub hardware_id: String,
    #[serde(deserialize_with = "bounded::vec")]
    pub values: Vec<KeyValue>,
}
impl DiagnosticStatus {
    pub const OK: u8 = 0;
    pub const WARN: u8 = 1;
    pub const ERROR: u8 = 2;
    pub const STALE: u8 = 3;
}

/// diagnostic_msgs/DiagnosticArray, published on `/diagnostics`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticArray {
    pub header: Header,
    #[serde(deserialize_with = "bounded::vec")]
    pub status: Vec<DiagnosticStatus>,
}
impl RosMessage for DiagnosticArray {
    const PACKAGE: &'static str = "diagnostic_msgs";
    const NAME: &'static str = "DiagnosticArray";
    const DEFINITION: &'static str = "\
std_msgs/Header header
DiagnosticStatus[] status
";
    const FIELDS: &'static [(&'static str, &'static str)] = &[
        ("std_msgs/Header", "header"),
        ("diagnostic_msgs/DiagnosticStatus[]", "status"),
    ];
    const DEPENDENCIES: &'static [&'static str] = &[
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "diagnostic_msgs/DiagnosticStatus",
        "diagnostic_msgs/KeyValue",
    ];
}

/// Parses the fields of a `.msg` text: `(type, name)` pairs, constants and comments skipped.
pub fn parse_msg_fields(definition: &str) -> Vec<(String, String)> {
    definition
        .lines()
        .map(|l| l.split('#').next().unwrap_or("").trim())
        .filter(|l| !l.is_empty())
        .filter_map(|l| {
            let mut parts = l.split_whitespace();
            let ty = parts.next()?;
            let rest = parts.collect::<Vec<_>>().join(" ");
            if rest.contains('=') {
                return None; // a constant (or a default value, which bagger does not use)
            }
            Some((ty.to_owned(), rest))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::de::{MapAccess, Visitor};
    use std::fmt;

    /// Collects a JSON object's keys in their order, with the kind of each value.
    struct Keys(Vec<(String, &'static str)>);

    impl<'de> Deserialize<'de> for Keys {
        fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            struct V;
            impl<'de> Visitor<'de> for V {
                type Value = Keys;
                fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                    f.write_str("an object")
                }
                fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<Keys, A::Error> {
                    let mut out = Vec::new();
                    while let Some(k) = m.next_key::<String>()? {
                        let v: serde_json::Value = m.next_value()?;
                        let kind = match v {
                            serde_json::Value::Bool(_) => "bool",
                            serde_json::Value::Number(_) => "number",
                            serde_json::Value::String(_) => "string",
                            serde_json::Value::Array(_) => "array",
                            serde_json::Value::Object(_) => "object",
                            serde_json::Value::Null => "null",
                        };
                        out.push((k, kind));
                    }
                    Ok(Keys(out))
                }
            }
            d.deserialize_map(V)
        }
    }

    fn json_kind(ros_type: &str) -> &'static str {
        if ros_type.ends_with(']') {
            return "array";
        }
        match ros_type {
            "bool" => "bool",
            "string" => "string",
            "int8" | "uint8" | "byte" | "int16" | "uint16" | "int32" | "uint32" | "int64"
            | "uint64" | "float32" | "float64" => "number",
            _ => "object",
        }
    }

    fn check<M: RosMessage>() {
        // 1. The .msg text and FIELDS agree.
        let parsed = parse_msg_fields(M::DEFINITION);
        let declared: Vec<(String, String)> = M::FIELDS
            .iter()
            .map(|(t, n)| {
                // Types inside the same package may be written without the package prefix.
                let t = t.strip_prefix(&format!("{}/", M::PACKAGE)).unwrap_or(t);
                (t.to_owned(), n.to_string())
            })
            .collect();
        let parsed_norm: Vec<(String, String)> = parsed
            .into_iter()
            .map(|(t, n)| {
                let t = t
                    .strip_prefix(&format!("{}/", M::PACKAGE))
                    .unwrap_or(&t)
                    .to_owned();
                (t, n)
            })
            .collect();
        assert_eq!(
            parsed_norm,
            declared,
            "{}: .msg and FIELDS differ",
            M::type_name()
        );
        // 2. The struct serialises the same fields, in the same order, of matching kinds.
        let json = serde_json::to_string(&M::default()).expect("serialise default");
        let keys: Keys = serde_json::from_str(&json).expect("object");
        let from_struct: Vec<(String, &str)> = keys.0;
        let expected: Vec<(String, &str)> = M::FIELDS
            .iter()
            .map(|(t, n)| (n.to_string(), json_kind(t)))
            .collect();
        assert_eq!(
            from_struct,
            expected,
            "{}: struct and .msg differ",
            M::type_name()
        );
        // 3. Every dependency has a definition.
        for d in M::DEPENDENCIES {
            assert!(dependency_definition(d).is_some(), "no definition for {d}");
        }
    }

    #[test]
    fn structs_mirror_msg_files() {
        check::<Observation>();
        check::<Command>();
        check::<Decision>();
        check::<EpisodeEvent>();
        check::<ArbiterStatus>();
        check::<PolicyUpdate>();
        check::<QueriedSample>();
        check::<ExpertRequest>();
        check::<ExpertDeferral>();
        check::<Handover>();
        check::<FleetQuery>();
        check::<FleetProgress>();
        check::<FleetAck>();
        check::<FleetModel>();
        check::<Float64MultiArray>();
        check::<JointState>();
        check::<DiagnosticArray>();
        check::<Bool>();
        check::<Float64>();
        check::<Twist>();
        check::<TwistStamped>();
    }

    #[test]
    fn every_msg_file_has_a_struct() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/msg/msg");
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .expect("msg/msg")
            .filter_map(|e| e.ok())
            .filter_map(|e| e.file_name().to_str().map(str::to_owned))
            .filter(|n| n.ends_with(".msg"))
            .map(|n| n.trim_end_matches(".msg").to_owned())
            .collect();
        names.sort();
        let mut known = vec![
            Observation::NAME,
            Command::NAME,
            Decision::NAME,
            EpisodeEvent::NAME,
            ArbiterStatus::NAME,
            PolicyUpdate::NAME,
            QueriedSample::NAME,
            ExpertRequest::NAME,
            ExpertDeferral::NAME,
            Handover::NAME,
            FleetQuery::NAME,
            FleetProgress::NAME,
            FleetAck::NAME,
            FleetModel::NAME,
        ];
        known.sort();
        assert_eq!(names, known);
        // And the CMakeLists lists each of them.
        let cmake =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/msg/CMakeLists.txt"))
                .expect("CMakeLists.txt");
        for n in &names {
            assert!(
                cmake.contains(&format!("\"msg/{n}.msg\"")),
                "{n} missing from CMakeLists"
            );
        }
    }

    #[test]
    fn cdr_round_trip_and_layout() {
        let d = Decision {
            header: Header {
                stamp: Time { sec: 3, nanosec: 7 },
                frame_id: "f".into(),
            },
            episode: 2,
            step: 9,
            source: Decision::SOURCE_EXPERT,
            mu: 0.5,
            sigma: 0.25,
            ucb: 1.0,
            tau: 0.15,
            reason: "ucb_above_tau".into(),
            query: true,
            model_version: 4,
        };
        let bytes = cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&d).expect("encode");
        // sec (4) nanosec (4) frame_id len (4) "f\0" (2) pad (2) episode (4) step (4)
        assert_eq!(&bytes[0..4], &3i32.to_le_bytes());
        assert_eq!(&bytes[8..12], &2u32.to_le_bytes());
        assert_eq!(&bytes[12..14], b"f\0");
        assert_eq!(&bytes[16..20], &2u32.to_le_bytes());
        let (back, _) =
            cdr_encoding::from_bytes::<Decision, byteorder::LittleEndian>(&bytes).expect("decode");
        assert_eq!(back, d);
    }
    fn encode<M: RosMessage>(m: &M) -> Vec<u8> {
        cdr_encoding::to_vec::<_, byteorder::LittleEndian>(m).expect("encode")
    }

    fn decode<M: RosMessage>(bytes: &[u8]) -> Result<M, cdr_encoding::Error> {
        cdr_encoding::from_bytes::<M, byteorder::LittleEndian>(bytes).map(|(m, _)| m)
    }

    fn command(len: usize) -> Command {
        Command {
            episode: 1,
            step: 2,
            data: vec![0.25; len],
            ..Command::default()
        }
    }

    #[test]
    fn sequences_up_to_the_limit_decode_and_longer_ones_are_refused() {
        let ok = command(limits::MAX_SEQUENCE_LEN);
        assert_eq!(decode::<Command>(&encode(&ok)).expect("at the limit"), ok);
        let err = decode::<Command>(&encode(&command(limits::MAX_SEQUENCE_LEN + 1)))
            .expect_err("one element above the limit");
        assert!(err.to_string().contains("at most 65536"), "{err}");
        // Every other sequence field too.
        let q = QueriedSample {
            expert_action: vec![0.0; limits::MAX_SEQUENCE_LEN + 1],
            ..QueriedSample::default()
        };
        assert!(decode::<QueriedSample>(&encode(&q)).is_err());
        let r = ExpertRequest {
            data: vec![0.0; limits::MAX_SEQUENCE_LEN + 1],
            ..ExpertRequest::default()
        };
        assert!(decode::<ExpertRequest>(&encode(&r)).is_err());
        let r = ExpertRequest {
            episode: 3,
            step: 4,
            data: vec![0.5; 11],
            reason: ExpertRequest::REASON_LABEL.into(),
            ..ExpertRequest::default()
        };
        assert_eq!(decode::<ExpertRequest>(&encode(&r)).expect("round trip"), r);
        let j = JointState {
            name: vec![String::new(); limits::MAX_SEQUENCE_LEN + 1],
            ..JointState::default()
        };
        assert!(decode::<JointState>(&encode(&j)).is_err());
    }

    #[test]
    fn an_announced_length_allocates_nothing() {
        // A Command whose data announces u32::MAX elements (34 GB) and carries two: refused
        // (a decoder that preallocated the announced length would abort here).
        let mut bytes = encode(&command(2));
        let len_at = bytes
            .windows(4)
            .rposition(|w| w == 2u32.to_le_bytes())
            .expect("the data length");
        assert_eq!(&bytes[len_at..len_at + 4], &2u32.to_le_bytes());
        bytes[len_at..len_at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode::<Command>(&bytes).is_err());
    }

    #[test]
    fn strings_above_the_limit_are_refused() {
        let mut c = command(2);
        c.header.frame_id = "x".repeat(limits::MAX_STRING_BYTES);
        assert_eq!(decode::<Command>(&encode(&c)).expect("at the limit"), c);
        c.header.frame_id.push('x');
        assert!(decode::<Command>(&encode(&c)).is_err());
        let d = Decision {
            reason: "r".repeat(limits::MAX_STRING_BYTES + 1),
            ..Decision::default()
        };
        assert!(decode::<Decision>(&encode(&d)).is_err());
        let h = Handover {
            reason: "r".repeat(limits::MAX_STRING_BYTES + 1),
            ..Handover::default()
        };
        assert!(decode::<Handover>(&encode(&h)).is_err());
        let r = ExpertRequest {
            reason: "r".repeat(limits::MAX_STRING_BYTES + 1),
            ..ExpertRequest::default()
        };
        assert!(decode::<ExpertRequest>(&encode(&r)).is_err());
    }

    #[test]
    fn a_policy_model_has_its_own_larger_limit() {
        let p = PolicyUpdate {
            model_version: 3,
            format: PolicyUpdate::FORMAT_SAFETENSORS_V1.into(),
            model: vec![7; 4 * limits::MAX_SEQUENCE_LEN],
            ..PolicyUpdate::default()
        };
        assert_eq!(
            decode::<PolicyUpdate>(&encode(&p)).expect("1/4 MiB model"),
            p
        );
        let big = PolicyUpdate {
            model: vec![7; limits::MAX_MODEL_BYTES + 1],
            ..p
        };
        assert!(decode::<PolicyUpdate>(&encode(&big)).is_err());
    }
}
