//! `bagger novice`: serves the novice policy the arbiter trains.
//!
//! Subscribes to `observation` and to `novice/policy` (latched); publishes one
//! `novice/command` per observation, stamped with the observation's episode and step and the
//! version of the policy that made it. Publishes nothing before it has a policy. A new policy
//! replaces the old one between two observations (the swap is a pointer assignment on the one
//! task that also answers observations, so no step sees half a policy).
//!
//! Parameters: `obs_dim` (0: any), `frame_id`; with `io: standard` (the arbiter's parameters
//! `state_type`, `state_topic`, `state_joints`, `state_fields`, `command_type`, `novice_topic`)
//! it also answers every state message (JointState / Float64MultiArray, through the arbiter's
//! adapter) with an unstamped command on `novice_topic` (Float64MultiArray or Twist).

use std::path::PathBuf;
use std::time::Instant;

use futures::StreamExt;
use ros2_client::{NodeOptions, ParameterValue};

use super::args::{NodeIdentity, RosArgs};
use super::params::{Constraint, ParamSet, ParamSpec, Range};
use super::{init_logging, open_node, publisher, qos, subscription, RosError, Spinner};
use crate::core::policy::NovicePolicy;
use crate::msgs::{Command, Header, Observation, PolicyUpdate};

/// Default node name.
pub const NODE_NAME: &str = "bagger_novice";

/// The novice's declared parameters.
pub fn param_specs() -> Vec<ParamSpec> {
    use ParameterValue as P;
    vec![
        ParamSpec {
            name: "obs_dim",
            default: P::Integer(0),
            description: "observation length the policy is fed (0: the policy's own)",
            runtime: false,
            constraint: Constraint::num(Range::closed(0.0, 65536.0)),
        },
        ParamSpec {
            name: "frame_id",
            default: P::String(String::new()),
            description: "frame_id of the commands' headers (empty: the observation's)",
            runtime: false,
            constraint: Constraint::Any,
        },
    ]
    .into_iter()
    .chain(super::standard_io::param_specs(false))
    .collect()
}

/// What `bagger novice` was asked to do.
#[derive(Debug, Clone, Default)]
pub struct NoviceOptions {
    /// A model file to start from (the arbiter's PolicyUpdates replace it).
    pub model: Option<PathBuf>,
    /// The command line (its `--ros-args` blocks are read).
    pub argv: Vec<String>,
}

struct Loaded {
    policy: NovicePolicy,
    version: u64,
}

/// Runs the novice node until Ctrl-C.
pub async fn run_novice(opts: NoviceOptions) -> Result<(), RosError> {
    let (ros, _) = RosArgs::parse(&opts.argv)?;
    init_logging(ros.log_level.as_deref());
    let id = NodeIdentity::new(&ros, NODE_NAME);
    let specs = param_specs();
    let params = ParamSet::load(&specs, &ros.params, &id.fully_qualified_name())?;
    for (name, origin) in &params.ignored {
        log::warn!("{origin}: {name} is not a parameter of {NODE_NAME}; ignored");
    }
    let frame_id = params.string("frame_id")?;
    let mut options = NodeOptions::new().enable_rosout(true);
    for (name, v) in params.iter() {
        options = options.declare_parameter(name, v.clone());
    }
    let initial: std::collections::BTreeMap<String, ParameterValue> =
        params.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    options = options.parameter_validator(Box::new(move |name, v| {
        if initial.get(name) == Some(v) {
            return Ok(());
        }
        Err(format!("{name} cannot be changed while bagger novice runs"))
    }));
    let (_ctx, mut node) = open_node(&id, options)?;
    let remaps = ros.remaps.clone();
    let (obs_topic, obs_sub) = subscription::<Observation>(
        &mut node,
        &id,
        &remaps,
        "observation",
        qos::reliable(qos::OBSERVATION_DEPTH),
    )?;
    let (policy_topic, policy_sub) =
        subscription::<PolicyUpdate>(&mut node, &id, &remaps, "novice/policy", qos::latched())?;
    let (cmd_topic, cmd_pub) = publisher::<Command>(
        &mut node,
        &id,
        &remaps,
        "novice/command",
        qos::reliable(qos::COMMAND_DEPTH),
    )?;
    let standard = match super::standard_io::io(&params)? {
        super::standard_io::Io::Standard => {
            let adapter = super::standard_io::state_adapter(&params, params.usize("obs_dim")?)?;
            let side = super::standard_dds::NoviceSide::open(
                &mut node,
                &id,
                &remaps,
                &adapter,
                &params.string("state_topic")?,
                super::standard_io::command_type(&params)?,
                &params.string("novice_topic")?,
                &frame_id,
            )?;
            log::info!("io standard: {} -> {}", side.names.0, side.names.1);
            Some((side, adapter))
        }
        super::standard_io::Io::Bagger => None,
    };
    let spinner = Spinner::start(&mut node)?;
    log::info!(
        "{} up: {obs_topic} -> {cmd_topic}, policy from {policy_topic}",
        id.fully_qualified_name()
    );

    let mut current: Option<Loaded> = None;
    if let Some(path) = &opts.model {
        let bytes =
            std::fs::read(path).map_err(|e| RosError::Model(format!("{}: {e}", path.display())))?;
        let (policy, version) = load_policy(&bytes)?;
        log::info!("policy version {version} from {}", path.display());
        current = Some(Loaded { policy, version });
    }

    let obs_dim = params.usize("obs_dim")?;
    let obs_stream = obs_sub.async_stream();
    tokio::pin!(obs_stream);
    let policy_stream = policy_sub.async_stream();
    tokio::pin!(policy_stream);
    let (std_side, mut std_adapter) = match standard {
        Some((s, a)) => (Some(s), Some(a)),
        None => (None, None),
    };
    let mut std_states = std_side.as_ref().map(|s| s.states());
    let mut served: u64 = 0;
    let mut skipped: u64 = 0;
    let ctrl_c = super::shutdown_signal();
    tokio::pin!(ctrl_c);
    loop {
        tokio::select! {
            // Polled in this order, not at random (tokio's default): a policy update that is
            // already here is swapped in before an observation that is also waiting is answered.
            // The arbiter publishes a new policy before the status that lets a lockstep sim start
            // the next episode, so when this task is scheduled late (a loaded machine) and finds
            // both, answering the observation first would send a command of the old version,
            // which the arbiter refuses (novice_version_mismatch: the expert acts and the step
            // is a query that timing, not the gate, decided).
            biased;
            _ = &mut ctrl_c => break,
            Some(r) = policy_stream.next() => match r {
                Ok((u, _)) => match decode_update(&u) {
                    Ok(policy) => {
                        if current.as_ref().is_some_and(|c| c.version == u.model_version) {
                            continue;
                        }
                        log::info!("policy version {} ({} bytes)", u.model_version, u.model.len());
                        current = Some(Loaded { policy, version: u.model_version });
                    }
                    Err(e) => log::error!("policy version {} rejected: {e}", u.model_version),
                },
                Err(e) => log::warn!("unreadable policy update: {e:?}"),
            },
            Some(r) = next_state(&mut std_states) => {
                let (Some(cur), Some(side), Some(adapter)) = (&current, &std_side, std_adapter.as_mut()) else {
                    continue;
                };
                adapter.dim = if obs_dim > 0 { obs_dim } else { cur.policy.obs_dim() };
                match r.map_err(|e| e.to_string()).and_then(|m| m.adapt(adapter).map_err(|e| e.to_string())) {
                    Ok(state) => match side.publish(&cur.policy.act(&state)) {
                        Ok(()) => served += 1,
                        Err(e) => log::warn!("publishing a command: {e}"),
                    },
                    Err(e) => {
                        skipped += 1;
                        if skipped.is_power_of_two() {
                            log::warn!("{skipped} states unusable; the last: {e}");
                        }
                    }
                }
            }
            Some(r) = obs_stream.next() => {
                let t0 = Instant::now();
                let obs = match r {
                    Ok((o, _)) => o,
                    Err(e) => {
                        log::warn!("unreadable observation: {e:?}");
                        continue;
                    }
                };
                let Some(cur) = &current else { continue };
                let want = if obs_dim > 0 { obs_dim } else { cur.policy.obs_dim() };
                if obs.data.len() != want || obs.data.iter().any(|x| !x.is_finite()) {
                    skipped += 1;
                    if skipped.is_power_of_two() {
                        log::warn!(
                            "{skipped} observations unusable (length {} for {want}, or not finite)",
                            obs.data.len()
                        );
                    }
                    continue;
                }
                let data = cur.policy.act(&obs.data);
                let frame = if frame_id.is_empty() { obs.header.frame_id.clone() } else { frame_id.clone() };
                let cmd = Command {
                    header: Header::now(&frame),
                    episode: obs.episode,
                    step: obs.step,
                    model_version: cur.version,
                    data,
                };
                if let Err(e) = cmd_pub.publish(cmd) {
                    log::warn!("publishing a command: {e:?}");
                }
                served += 1;
                if served == 1 {
                    log::info!("first command in {:?}", t0.elapsed());
                }
            }
        }
    }
    log::info!("served {served} commands");
    spinner.stop(node).await;
    Ok(())
}

fn decode_update(u: &PolicyUpdate) -> Result<NovicePolicy, RosError> {
    if u.format != PolicyUpdate::FORMAT_SAFETENSORS_V1 {
        return Err(RosError::Model(format!("unknown format {:?}", u.format)));
    }
    NovicePolicy::from_bytes(&u.model).map_err(|e| RosError::Model(e.to_string()))
}

/// A model file (a whole Model, or a bare NovicePolicy) as a policy and its version.
fn load_policy(bytes: &[u8]) -> Result<(NovicePolicy, u64), RosError> {
    match crate::core::model::Model::from_bytes(bytes) {
        Ok(m) => Ok((m.novice, m.version)),
        Err(e) => NovicePolicy::from_bytes(bytes)
            .map(|p| (p, 0))
            .map_err(|e2| RosError::Model(format!("not a model ({e}) nor a policy ({e2})"))),
    }
}

/// The next io-standard state (never, in bagger io).
async fn next_state<S: futures::Stream + Unpin>(s: &mut Option<S>) -> Option<S::Item> {
    match s {
        Some(s) => s.next().await,
        None => std::future::pending().await,
    }
}
