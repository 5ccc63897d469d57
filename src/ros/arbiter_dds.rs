//! `bagger arbiter` on DDS: the thin wrapper around [`ArbiterNode`].
//!
//! One tokio task owns the node and turns each subscription, timer and channel into one event
//! call; [`DdsOutputs`] publishes what the node hands out and runs retrains on the blocking pool
//! (`spawn_blocking`), never on that task. Nothing here decides anything.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use futures::StreamExt;
use ros2_client::{NodeOptions, ParameterValue, Publisher};
use tokio::sync::mpsc;

use super::arbiter_node::{ArbiterNode, NodeInit, Outputs, TrainJob, TrainResult};
use super::arbiter_params::{check_runtime, param_specs, Settings};
use super::args::{NodeIdentity, RosArgs};
use super::params::ParamSet;
use super::recorder::RecorderTopics;
use super::{init_logging, open_node, publisher, qos, subscription, RosError, Spinner};
use crate::core::model::Model;
use crate::msgs::{
    ArbiterStatus, Command, Decision, DiagnosticArray, EpisodeEvent, Observation, PolicyUpdate,
};
use crate::record::{resume, QUERIES_TOPIC};

use super::arbiter_node::NODE_NAME;

/// What `bagger arbiter` was asked to do.
#[derive(Debug, Clone, Default)]
pub struct ArbiterOptions {
    pub record_dir: Option<PathBuf>,
    /// A bag directory to rebuild D from; recording carries on into it.
    pub resume: Option<PathBuf>,
    /// A model file to start from.
    pub model: Option<PathBuf>,
    /// The command line (its `--ros-args` blocks are read).
    pub argv: Vec<String>,
}

/// The node's publishers, and the channel retrains report on.
struct DdsOutputs {
    command: Publisher<Command>,
    decision: Publisher<Decision>,
    status: Publisher<ArbiterStatus>,
    policy: Publisher<PolicyUpdate>,
    diagnostics: Publisher<DiagnosticArray>,
    trained: mpsc::UnboundedSender<TrainResult>,
}

impl Outputs for DdsOutputs {
    fn command(&mut self, c: Command) {
        if let Err(e) = self.command.publish(c) {
            log::error!("publishing a command: {e:?}");
        }
    }
    fn decision(&mut self, d: Decision) {
        if let Err(e) = self.decision.publish(d) {
            log::error!("publishing a decision: {e:?}");
        }
    }
    fn status(&mut self, s: ArbiterStatus) {
        if let Err(e) = self.status.publish(s) {
            log::error!("publishing the status: {e:?}");
        }
    }
    fn policy(&mut self, p: PolicyUpdate) {
        let v = p.model_version;
        if let Err(e) = self.policy.publish(p) {
            log::error!("publishing policy {v}: {e:?}");
        }
    }
    fn diagnostics(&mut self, d: DiagnosticArray) {
        if let Err(e) = self.diagnostics.publish(d) {
            log::warn!("publishing diagnostics: {e:?}");
        }
    }
    fn train(&mut self, job: TrainJob) {
        let tx = self.trained.clone();
        tokio::task::spawn_blocking(move || {
            let _ = tx.send(job.run());
        });
    }
}

/// Runs the arbiter node until Ctrl-C or SIGTERM.
pub async fn run_arbiter(opts: ArbiterOptions) -> Result<(), RosError> {
    let (ros, _) = RosArgs::parse(&opts.argv)?;
    init_logging(ros.log_level.as_deref());
    let id = NodeIdentity::new(&ros, NODE_NAME);
    let fqn = id.fully_qualified_name();
    let specs = param_specs();
    let params = ParamSet::load(&specs, &ros.params, &fqn)?;
    for (name, origin) in &params.ignored {
        log::warn!("{origin}: {name} is not a parameter of {NODE_NAME}; ignored");
    }
    let settings = Settings::from_params(&params)?;
    // Everything read from disk before DDS starts: a bad file costs no participant.
    let resume = opts.resume.as_deref().map(resume).transpose()?;
    let model = match &opts.model {
        Some(path) => {
            let m = Model::load(path)
                .map_err(|e| RosError::Model(format!("{}: {e}", path.display())))?;
            log::info!("model version {} from {}", m.version, path.display());
            Some(m)
        }
        None => None,
    };

    // Parameters, with tau and k settable at run time.
    let (param_tx, mut param_rx) = mpsc::unbounded_channel::<(String, ParameterValue)>();
    let mut options = NodeOptions::new().enable_rosout(true);
    for (name, v) in params.iter() {
        options = options.declare_parameter(name, v.clone());
    }
    let initial: std::collections::BTreeMap<String, ParameterValue> =
        params.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    options = options
        .parameter_validator(Box::new(move |name, v| {
            // The declared values themselves pass (ros2-client validates them at creation).
            if initial.get(name) == Some(v) {
                return Ok(());
            }
            check_runtime(name, v)
        }))
        .parameter_set_action(Box::new(move |name, v| {
            param_tx
                .send((name.to_owned(), v.clone()))
                .map_err(|_| "the arbiter is shutting down".to_owned())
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
    let (novice_topic, novice_sub) = subscription::<Command>(
        &mut node,
        &id,
        &remaps,
        "novice/command",
        qos::reliable(qos::COMMAND_DEPTH),
    )?;
    let (expert_topic, expert_sub) = subscription::<Command>(
        &mut node,
        &id,
        &remaps,
        "expert/command",
        qos::reliable(qos::COMMAND_DEPTH),
    )?;
    let (episode_topic, episode_sub) = subscription::<EpisodeEvent>(
        &mut node,
        &id,
        &remaps,
        "episode",
        qos::reliable(qos::EPISODE_DEPTH),
    )?;
    let (cmd_topic, cmd_pub) = publisher::<Command>(
        &mut node,
        &id,
        &remaps,
        "command",
        qos::reliable(qos::COMMAND_DEPTH),
    )?;
    let (decision_topic, decision_pub) = publisher::<Decision>(
        &mut node,
        &id,
        &remaps,
        "decision",
        qos::reliable(qos::DECISION_DEPTH),
    )?;
    let (_, status_pub) =
        publisher::<ArbiterStatus>(&mut node, &id, &remaps, "arbiter/status", qos::latched())?;
    let (_, policy_pub) =
        publisher::<PolicyUpdate>(&mut node, &id, &remaps, "novice/policy", qos::latched())?;
    let (_, diag_pub) = publisher::<DiagnosticArray>(
        &mut node,
        &id,
        &remaps,
        "/diagnostics",
        qos::reliable(qos::DIAGNOSTICS_DEPTH),
    )?;
    let queries_topic = id.resolve(QUERIES_TOPIC, &remaps)?;

    let spinner = Spinner::start(&mut node)?;

    let record_dir = opts
        .resume
        .clone()
        .or_else(|| opts.record_dir.clone())
        .or_else(|| settings.record_dir.clone());
    let startup_wait = settings.startup_wait;
    let mode = settings.arbiter.mode;
    let mut arb = ArbiterNode::new(NodeInit {
        settings,
        fqn: fqn.clone(),
        topics: RecorderTopics {
            queries: queries_topic,
            decisions: decision_topic.clone(),
            observation: obs_topic.clone(),
            novice: novice_topic,
            expert: expert_topic.clone(),
            episode: episode_topic,
        },
        record_dir,
        resume,
        model,
    })?;
    let (train_tx, mut train_rx) = mpsc::unbounded_channel::<TrainResult>();
    let mut out = DdsOutputs {
        command: cmd_pub,
        decision: decision_pub,
        status: status_pub,
        policy: policy_pub,
        diagnostics: diag_pub,
        trained: train_tx,
    };
    arb.start(&mut out);

    // The sim starts a lockstep run on this latched status. Announce it once the expert's
    // publisher is matched: commands the expert sends before that match are lost (volatile
    // topic), and the arbiter would fall back on those steps.
    let t0 = Instant::now();
    let mut expert_matched = startup_wait.is_zero();
    if !startup_wait.is_zero() {
        // Event-driven (the spinner feeds it); polling get_publisher_count logs an ERROR while
        // the node does not know its own reader yet.
        match tokio::time::timeout(startup_wait, expert_sub.wait_for_publisher(&node)).await {
            Ok(()) => {
                expert_matched = true;
                log::info!(
                    "expert publisher on {expert_topic} matched after {:.2} s",
                    t0.elapsed().as_secs_f64()
                )
            }
            Err(_) => log::warn!(
                "no publisher on {expert_topic} matched within {:.1} s; announcing anyway (the expert's first commands may be missed)",
                startup_wait.as_secs_f64()
            ),
        }
    }
    arb.announce(&mut out);
    let g = arb.gate_config();
    log::info!(
        "{fqn} up: {obs_topic} -> {cmd_topic} (+ {decision_topic}); gate {} tau {} k {}; {} mode",
        arb.arbiter().gate_name(),
        g.tau,
        g.k,
        mode.as_str()
    );

    let obs_stream = obs_sub.async_stream();
    tokio::pin!(obs_stream);
    let novice_stream = novice_sub.async_stream();
    tokio::pin!(novice_stream);
    let expert_stream = expert_sub.async_stream();
    tokio::pin!(expert_stream);
    let episode_stream = episode_sub.async_stream();
    tokio::pin!(episode_stream);
    let mut diag_tick = tokio::time::interval(Duration::from_secs(1));
    diag_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let ctrl_c = super::shutdown_signal();
    tokio::pin!(ctrl_c);
    let mut late_match = Box::pin(expert_sub.wait_for_publisher(&node));

    loop {
        let deadline = arb.next_deadline();
        let sleep = async {
            match deadline {
                Some(d) => tokio::time::sleep_until(tokio::time::Instant::from_std(d)).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            biased;
            _ = &mut ctrl_c => break,
            // Episode events first: a START ready together with its first observation is
            // handled before it.
            Some(r) = episode_stream.next() => match r {
                Ok((ev, _)) => arb.on_episode(ev, Instant::now(), &mut out),
                Err(e) => arb.on_malformed("episode event", &format!("{e:?}")),
            },
            Some(r) = obs_stream.next() => match r {
                Ok((o, _)) => arb.on_observation(o, Instant::now(), &mut out),
                Err(e) => arb.on_malformed("observation", &format!("{e:?}")),
            },
            Some(r) = expert_stream.next() => match r {
                Ok((c, _)) => arb.on_expert(c, Instant::now(), &mut out),
                Err(e) => arb.on_malformed("expert command", &format!("{e:?}")),
            },
            Some(r) = novice_stream.next() => match r {
                Ok((c, _)) => arb.on_novice(c, Instant::now(), &mut out),
                Err(e) => arb.on_malformed("novice command", &format!("{e:?}")),
            },
            _ = sleep => arb.on_deadline(Instant::now(), &mut out),
            Some(t) = train_rx.recv() => arb.on_trained(t, &mut out),
            Some((name, v)) = param_rx.recv() => arb.on_parameter(&name, &v),
            _ = diag_tick.tick() => arb.on_tick(Instant::now(), &mut out),
            _ = &mut late_match, if !expert_matched => {
                expert_matched = true;
                log::warn!(
                    "expert publisher on {expert_topic} matched late, {:.2} s after the node started",
                    t0.elapsed().as_secs_f64()
                );
            }
        }
    }
    drop(late_match);
    arb.shutdown(Instant::now(), &mut out);
    spinner.stop(node).await;
    Ok(())
}
