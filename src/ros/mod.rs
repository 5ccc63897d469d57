//! The ROS 2 layer: node wiring, names and remapping, parameters, diagnostics.
//!
//! ros2-client (on RustDDS) does not parse `--ros-args` nor read `ROS_DOMAIN_ID`; [`args`] and
//! [`params`] do the first, [`open_node`] the second. Its spinner runs as a tokio task (without
//! it the parameter services do not answer).
//!
//! Topics and their QoS (relative names, moved by `__ns` and remapping) are in
//! docs/ARCHITECTURE.md; [`qos`] has them as code.

pub mod arbiter_dds;
pub mod arbiter_node;
pub mod arbiter_params;
pub mod args;
pub mod deadline_timer;
pub mod diagnostics;
pub mod graph;
pub mod in_process_novice;
pub mod novice_node;
pub mod params;
pub mod pinning;
pub mod recorder;
pub mod standard_dds;
pub mod standard_io;
pub mod standard_node;
pub mod step_timing;
pub mod step_trace;

use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher,
    Subscription,
};
use thiserror::Error;

use crate::msgs::RosMessage;
use args::{ArgsError, NodeIdentity, Remap};

/// Errors of the ROS layer.
#[derive(Debug, Error)]
pub enum RosError {
    #[error(transparent)]
    Args(#[from] ArgsError),
    #[error(transparent)]
    Params(#[from] params::ParamError),
    #[error("ROS_DOMAIN_ID={0:?} is not a domain id (0..=232)")]
    DomainId(String),
    #[error("ROS 2 / DDS: {0}")]
    Dds(#[from] DdsError),
    #[error("invalid name {0}")]
    Name(String),
    #[error("configuration: {0}")]
    Config(String),
    #[error(transparent)]
    Record(#[from] crate::record::RecordError),
    #[error("model: {0}")]
    Model(String),
    #[error("DDS Security: {0}")]
    Security(#[from] crate::security::SecurityError),
}

/// A ROS 2 entity (context, node, topic, endpoint, spinner) ros2-client could not create.
/// Shown with the library's `Debug` form, which names the DDS cause (its `Display` drops it).
#[derive(Debug, Error)]
pub enum DdsError {
    #[error("{0:?}")]
    Create(ros2_client::CreateError),
    #[error("{0:?}")]
    Node(ros2_client::NodeCreateError),
}

impl From<ros2_client::CreateError> for DdsError {
    fn from(e: ros2_client::CreateError) -> DdsError {
        DdsError::Create(e)
    }
}

impl From<ros2_client::NodeCreateError> for DdsError {
    fn from(e: ros2_client::NodeCreateError) -> DdsError {
        DdsError::Node(e)
    }
}

impl RosError {
    fn dds(e: impl Into<DdsError>) -> RosError {
        RosError::Dds(e.into())
    }
}

/// The DDS domain from `ROS_DOMAIN_ID` (0 when unset or empty, as rcl does).
pub fn domain_id_from_env() -> Result<u16, RosError> {
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(s) if s.trim().is_empty() => Ok(0),
        Ok(s) => match s.trim().parse::<u16>() {
            Ok(d) if d <= 232 => Ok(d),
            _ => Err(RosError::DomainId(s)),
        },
    }
}

/// Opens the DDS domain of `ROS_DOMAIN_ID` and a node on it, with DDS Security when the ROS
/// security environment asks for it (`crate::security`: Enforce without a valid enclave is an
/// error here, before any participant exists).
pub fn open_node(id: &NodeIdentity, options: NodeOptions) -> Result<(Context, Node), RosError> {
    let domain = domain_id_from_env()?;
    let mut ctx_options = ContextOptions::new().domain_id(domain);
    match crate::security::resolve(
        &crate::security::SecurityEnv::from_env(),
        id.enclave.as_deref(),
    )? {
        crate::security::SecurityDecision::Off => {}
        crate::security::SecurityDecision::Unsecured { warning } => log::warn!("{warning}"),
        crate::security::SecurityDecision::Secure { enclave, dir } => {
            log::info!("DDS Security on: enclave {enclave} ({})", dir.display());
            // `ros2 security` writes unencrypted keys: no password.
            ctx_options = ctx_options.enable_security(dir, String::new());
        }
    }
    let ctx = Context::with_options(ctx_options).map_err(RosError::dds)?;
    let name = NodeName::new(&id.namespace, &id.name).map_err(|e| RosError::Name(e.to_string()))?;
    let node = ctx.new_node(name, options).map_err(RosError::dds)?;
    Ok((ctx, node))
}

/// The node's spinner (parameter services, graph events) as a tokio task. [`Spinner::stop`]
/// drops the node, which tells the spinner to end, and waits for it while the node's context
/// is still alive: left to the runtime's shutdown, its entities were removed from an already
/// closed participant, one ERROR line each (13 per node at every shutdown).
pub struct Spinner(tokio::task::JoinHandle<()>);

impl Spinner {
    pub fn start(node: &mut Node) -> Result<Spinner, RosError> {
        let spinner = node.spinner().map_err(RosError::dds)?;
        Ok(Spinner(tokio::spawn(async move {
            if let Err(e) = spinner.spin().await {
                log::error!("spinner stopped: {e:?}");
            }
        })))
    }

    pub async fn stop(self, node: Node) {
        drop(node);
        let mut task = self.0;
        if tokio::time::timeout(std::time::Duration::from_secs(2), &mut task)
            .await
            .is_err()
        {
            log::warn!("the node's spinner did not stop in 2 s; aborting it");
            task.abort();
        }
    }
}

/// The QoS of each topic (docs/ARCHITECTURE.md).
pub mod qos {
    use ros2_client::qos::{Durability, History, QosProfile, Reliability, WhenFull};

    use crate::record::TopicQos;

    /// Reliable, volatile, keep last `depth`.
    pub fn reliable(depth: usize) -> QosProfile {
        QosProfile::publisher_default()
            .reliability(Reliability::Reliable {
                when_full: WhenFull::DEFAULT,
            })
            .durability(Durability::Volatile)
            .history(History::KeepLast { depth })
    }

    /// An input reader under publisher pinning: keep all instead of keep last `depth`. The
    /// writers of a topic share a keep-last reader's history, so a burst from an unpermitted
    /// writer could push the permitted writer's sample out before it is taken and checked
    /// (issue 11: a rogue publishing 12 steps ahead stalled the loop).
    pub fn pinned_input(depth: usize, pinned: bool) -> QosProfile {
        if pinned {
            reliable(depth).history(History::KeepAll)
        } else {
            reliable(depth)
        }
    }

    /// Reliable, transient local, keep last 1: a latched topic.
    pub fn latched() -> QosProfile {
        reliable(1).durability(Durability::TransientLocal)
    }

    /// As recorded in MCAP.
    pub fn as_recorded(q: &QosProfile) -> TopicQos {
        TopicQos {
            reliable: matches!(q.reliability, Reliability::Reliable { .. }),
            transient_local: q.durability == Durability::TransientLocal,
            depth: match q.history {
                History::KeepLast { depth } => depth as u32,
                History::KeepAll => 0,
            },
        }
    }

    pub const OBSERVATION_DEPTH: usize = 10;
    pub const COMMAND_DEPTH: usize = 10;
    pub const DECISION_DEPTH: usize = 100;
    pub const EPISODE_DEPTH: usize = 10;
    pub const DIAGNOSTICS_DEPTH: usize = 10;
}

/// Resolves `name` for this node (namespace, remapping) to a ros2-client absolute name.
pub fn topic_name(
    id: &NodeIdentity,
    remaps: &[Remap],
    name: &str,
) -> Result<(String, Name), RosError> {
    let full = id.resolve(name, remaps)?;
    let n = Name::parse(&full).map_err(|e| RosError::Name(format!("{full}: {e}")))?;
    Ok((full, n))
}

/// A publisher of `M` on the resolved `name`.
pub fn publisher<M: RosMessage>(
    node: &mut Node,
    id: &NodeIdentity,
    remaps: &[Remap],
    name: &str,
    qos: ros2_client::QosProfile,
) -> Result<(String, Publisher<M>), RosError> {
    let (full, n) = topic_name(id, remaps, name)?;
    let topic = node
        .create_topic(&n, MessageTypeName::new(M::PACKAGE, M::NAME), &qos)
        .map_err(RosError::dds)?;
    let p = node
        .create_publisher::<M>(&topic, Some(qos))
        .map_err(RosError::dds)?;
    Ok((full, p))
}

/// A subscription to `M` on the resolved `name`.
pub fn subscription<M: RosMessage>(
    node: &mut Node,
    id: &NodeIdentity,
    remaps: &[Remap],
    name: &str,
    qos: ros2_client::QosProfile,
) -> Result<(String, Subscription<M>), RosError> {
    let (full, n) = topic_name(id, remaps, name)?;
    let topic = node
        .create_topic(&n, MessageTypeName::new(M::PACKAGE, M::NAME), &qos)
        .map_err(RosError::dds)?;
    let s = node
        .create_subscription::<M>(&topic, Some(qos))
        .map_err(RosError::dds)?;
    Ok((full, s))
}

/// Initialises `env_logger` at the `--log-level` given (else `RUST_LOG`, else info), and sets
/// the process's DDS sample size limit to [`MAX_POLICY_SAMPLE_BYTES`] (every node calls this
/// before it opens DDS; see [`limit_message_sizes`] for a lower one).
pub fn init_logging(level: Option<&str>) {
    let filter = match level {
        Some("fatal") => "error".to_owned(),
        Some(l) => l.to_lowercase(),
        None => std::env::var("RUST_LOG").unwrap_or_else(|_| "info".to_owned()),
    };
    // RustDDS is chatty at info. `rustdds::structure::sequence_number` is off: its only lines
    // are `from_base_and_set` truncating an ACKNACK / NACK_FRAG set to the 256 numbers RTPS
    // allows (spec-correct, and the rest is asked for in the next NACK), logged at ERROR on
    // every NACK of a sample of more than 256 fragments: 1902 lines in 20 s for one 80 MB
    // command (issue 10, item 7), and nothing a user can act on. `rustdds::oversized_sample`
    // (the vendored patch) is the one warning per sample dropped by `limit_message_sizes`.
    let spec = format!(
        "rustdds=error,rustdds::structure::sequence_number=off,rustdds::oversized_sample=warn,\
         ros2_client=warn,{filter}"
    );
    let _ = env_logger::Builder::new()
        .parse_filters(&spec)
        .format_timestamp_millis()
        .try_init();
    limit_message_sizes(MAX_POLICY_SAMPLE_BYTES);
}

/// Resolves on SIGINT (Ctrl-C) or SIGTERM (what launch scripts, systemd and `ros2 launch` send),
/// so that a node closes its recording, with the MCAP footer and summary, before it exits.
pub async fn shutdown_signal() {
    use tokio::signal::unix::{signal, SignalKind};
    match signal(SignalKind::terminate()) {
        Ok(mut term) => {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
        }
        Err(e) => {
            log::warn!("cannot listen for SIGTERM ({e}); only Ctrl-C stops the node cleanly");
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}

pub use crate::msgs::limits::{MAX_POLICY_SAMPLE_BYTES, MAX_SAMPLE_BYTES};

/// The largest DDS sample (serialized bytes) this process reassembles, for every participant
/// and reader in it: the vendored RustDDS (vendor/README.md) drops the fragments of a larger
/// sample before allocating it, logs one warning per sample, and a reliable reader acknowledges
/// it as if the writer had sent a GAP, so the samples after it are delivered. Samples that fit
/// in one datagram (below about 64 KiB) are not fragmented and never reach this check; the
/// decoders' own limits (`msgs::limits`) refuse them. A node that subscribes to no
/// PolicyUpdate (the arbiter) can use [`MAX_SAMPLE_BYTES`].
pub fn limit_message_sizes(max_sample_bytes: usize) {
    rustdds::set_max_sample_size(max_sample_bytes);
}
