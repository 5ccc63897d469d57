//! `bagger arbiter` on DDS: the thin wrapper around [`ArbiterNode`].
//!
//! One tokio task owns the node and turns each subscription, timer and channel into one event
//! call; [`DdsOutputs`] publishes what the node hands out and runs retrains on the blocking pool
//! (`spawn_blocking`), never on that task. Nothing here decides anything.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use futures::StreamExt;
use ros2_client::{Context, Node, NodeOptions, ParameterValue, Publisher, Subscription};
use tokio::sync::mpsc;

use super::arbiter_node::{ArbiterNode, NodeInit, Outputs, TrainJob, TrainResult};
use super::arbiter_params::{check_runtime_allowed, param_specs, Settings};
use super::args::{NodeIdentity, Remap, RosArgs};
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

/// The node's publishers, and the channel retrains report on. The latched topics' last
/// messages are kept: a rebuilt DDS side publishes them again.
struct DdsOutputs {
    pubs: Pubs,
    trained: mpsc::UnboundedSender<TrainResult>,
    last_status: Option<ArbiterStatus>,
    last_policy: Option<PolicyUpdate>,
    /// Tags each command for robots without DDS Security (`BAGGER_COMMAND_KEY`).
    mac: Option<crate::security::command_mac::CommandMac>,
}

struct Pubs {
    command: Publisher<Command>,
    decision: Publisher<Decision>,
    status: Publisher<ArbiterStatus>,
    policy: Publisher<PolicyUpdate>,
    diagnostics: Publisher<DiagnosticArray>,
}

impl DdsOutputs {
    /// Swaps in a rebuilt DDS side's publishers (returning the old ones) and publishes the
    /// latched policy and status again on them.
    fn replace(&mut self, pubs: Pubs) -> Pubs {
        let old = std::mem::replace(&mut self.pubs, pubs);
        if let Some(p) = self.last_policy.clone() {
            self.policy(p);
        }
        if let Some(s) = self.last_status.clone() {
            self.status(s);
        }
        old
    }
}

impl Outputs for DdsOutputs {
    fn command(&mut self, mut c: Command) {
        if let Some(Err(e)) = self.mac.as_ref().map(|m| m.sign(&mut c)) {
            log::error!("tagging a command: {e}");
        }
        if let Err(e) = self.pubs.command.publish(c) {
            log::error!("publishing a command: {e:?}");
        }
    }
    fn decision(&mut self, d: Decision) {
        if let Err(e) = self.pubs.decision.publish(d) {
            log::error!("publishing a decision: {e:?}");
        }
    }
    fn status(&mut self, s: ArbiterStatus) {
        self.last_status = Some(s.clone());
        if let Err(e) = self.pubs.status.publish(s) {
            log::error!("publishing the status: {e:?}");
        }
    }
    fn policy(&mut self, p: PolicyUpdate) {
        let v = p.model_version;
        self.last_policy = Some(p.clone());
        if let Err(e) = self.pubs.policy.publish(p) {
            log::error!("publishing policy {v}: {e:?}");
        }
    }
    fn diagnostics(&mut self, d: DiagnosticArray) {
        if let Err(e) = self.pubs.diagnostics.publish(d) {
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

/// Fresh DDS participants the arbiter builds at start when the expert's publisher has not
/// matched within `startup_wait_ms` (each after one more such wait), before it announces
/// anyway: the RustDDS <-> Fast DDS discovery miss under load is not cured by waiting, and a
/// new participant is (docs/BENCHMARKS.md, Startup).
pub const STARTUP_REBUILDS: u32 = 2;

/// One DDS side of the node: its participant, node, spinner and subscriptions. Everything the
/// arbiter knows lives in [`ArbiterNode`], so this can be torn down and built again.
struct DdsSide {
    ctx: Context,
    node: Node,
    spinner: Spinner,
    obs: Subscription<Observation>,
    novice: Subscription<Command>,
    expert: Subscription<Command>,
    episode: Subscription<EpisodeEvent>,
}

/// The resolved names of the node's topics.
struct TopicNames {
    obs: String,
    novice: String,
    expert: String,
    episode: String,
    command: String,
    decision: String,
}

impl DdsSide {
    fn open(
        id: &NodeIdentity,
        remaps: &[Remap],
        options: NodeOptions,
    ) -> Result<(DdsSide, Pubs, TopicNames), RosError> {
        let (ctx, mut node) = open_node(id, options)?;
        let n = &mut node;
        let (obs_topic, obs) = subscription::<Observation>(
            n,
            id,
            remaps,
            "observation",
            qos::reliable(qos::OBSERVATION_DEPTH),
        )?;
        let (novice_topic, novice) = subscription::<Command>(
            n,
            id,
            remaps,
            "novice/command",
            qos::reliable(qos::COMMAND_DEPTH),
        )?;
        let (expert_topic, expert) = subscription::<Command>(
            n,
            id,
            remaps,
            "expert/command",
            qos::reliable(qos::COMMAND_DEPTH),
        )?;
        let (episode_topic, episode) = subscription::<EpisodeEvent>(
            n,
            id,
            remaps,
            "episode",
            qos::reliable(qos::EPISODE_DEPTH),
        )?;
        let (cmd_topic, command) =
            publisher::<Command>(n, id, remaps, "command", qos::reliable(qos::COMMAND_DEPTH))?;
        let (decision_topic, decision) = publisher::<Decision>(
            n,
            id,
            remaps,
            "decision",
            qos::reliable(qos::DECISION_DEPTH),
        )?;
        let (_, status) =
            publisher::<ArbiterStatus>(n, id, remaps, "arbiter/status", qos::latched())?;
        let (_, policy) =
            publisher::<PolicyUpdate>(n, id, remaps, "novice/policy", qos::latched())?;
        let (_, diagnostics) = publisher::<DiagnosticArray>(
            n,
            id,
            remaps,
            "/diagnostics",
            qos::reliable(qos::DIAGNOSTICS_DEPTH),
        )?;
        let spinner = Spinner::start(&mut node)?;
        let side = DdsSide {
            ctx,
            node,
            spinner,
            obs,
            novice,
            expert,
            episode,
        };
        let pubs = Pubs {
            command,
            decision,
            status,
            policy,
            diagnostics,
        };
        let names = TopicNames {
            obs: obs_topic,
            novice: novice_topic,
            expert: expert_topic,
            episode: episode_topic,
            command: cmd_topic,
            decision: decision_topic,
        };
        Ok((side, pubs, names))
    }

    /// Ends this side: its endpoints, then the node (and its spinner), then the participant.
    async fn close(self, pubs: Pubs) {
        let DdsSide {
            ctx,
            node,
            spinner,
            obs,
            novice,
            expert,
            episode,
        } = self;
        drop((pubs, obs, novice, expert, episode));
        spinner.stop(node).await;
        drop(ctx);
    }
}

/// Runs the arbiter node until Ctrl-C or SIGTERM.
pub async fn run_arbiter(opts: ArbiterOptions) -> Result<(), RosError> {
    let (ros, _) = RosArgs::parse(&opts.argv)?;
    init_logging(ros.log_level.as_deref());
    // The arbiter receives no PolicyUpdate: every sample it reads fits the lower limit (a
    // Command or Observation at the decoders' 65 536 elements is 512 KiB).
    super::limit_message_sizes(super::MAX_SAMPLE_BYTES);
    let id = NodeIdentity::new(&ros, NODE_NAME);
    let fqn = id.fully_qualified_name();
    let specs = param_specs();
    let params = ParamSet::load(&specs, &ros.params, &fqn)?;
    for (name, origin) in &params.ignored {
        log::warn!("{origin}: {name} is not a parameter of {NODE_NAME}; ignored");
    }
    let settings = Settings::from_params(&params)?;
    let allow_runtime = settings.allow_runtime_params;
    let mut pin = super::pinning::Pinning::parse(&settings.pinned_publishers)
        .map_err(|e| RosError::Config(format!("pinned_publishers: {e}")))?;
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

    // Parameters, with tau and k settable at run time. A function: a rebuilt DDS side
    // declares them again (with the values set at run time so far).
    let (param_tx, mut param_rx) = mpsc::unbounded_channel::<(String, ParameterValue)>();
    let declared: std::collections::BTreeMap<String, ParameterValue> =
        params.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    let node_options = |current: &std::collections::BTreeMap<String, ParameterValue>| {
        let mut options = NodeOptions::new().enable_rosout(true);
        for (name, v) in current {
            options = options.declare_parameter(name, v.clone());
        }
        let initial = current.clone();
        let tx = param_tx.clone();
        options
            .parameter_validator(Box::new(move |name, v| {
                // The declared values themselves pass (ros2-client validates them at creation).
                if initial.get(name) == Some(v) {
                    return Ok(());
                }
                check_runtime_allowed(allow_runtime, name, v)
            }))
            .parameter_set_action(Box::new(move |name, v| {
                tx.send((name.to_owned(), v.clone()))
                    .map_err(|_| "the arbiter is shutting down".to_owned())
            }))
    };
    let mut current = declared;
    let remaps = ros.remaps.clone();
    let (mut dds, pubs, names) = DdsSide::open(&id, &remaps, node_options(&current))?;
    let queries_topic = id.resolve(QUERIES_TOPIC, &remaps)?;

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
            decisions: names.decision.clone(),
            observation: names.obs.clone(),
            novice: names.novice.clone(),
            expert: names.expert.clone(),
            episode: names.episode.clone(),
        },
        record_dir,
        resume,
        model,
    })?;
    let (train_tx, mut train_rx) = mpsc::unbounded_channel::<TrainResult>();
    let mut out = DdsOutputs {
        pubs,
        trained: train_tx,
        last_status: None,
        last_policy: None,
        mac: crate::security::command_mac::CommandMac::from_env()?,
    };
    arb.start(&mut out);
    let expert_topic = names.expert.clone();

    // The sim starts a lockstep run on this latched status. Announce it once the expert's
    // publisher is matched: commands the expert sends before that match are lost (volatile
    // topic), and the arbiter would fall back on those steps. When it has not matched within
    // startup_wait, a fresh DDS side (up to STARTUP_REBUILDS times) before announcing anyway.
    let t0 = Instant::now();
    let mut expert_matched = startup_wait.is_zero();
    let mut rebuilds = 0;
    while !expert_matched {
        // Event-driven (the spinner feeds it); polling get_publisher_count logs an ERROR while
        // the node does not know its own reader yet.
        let wait = dds.expert.wait_for_publisher(&dds.node);
        if tokio::time::timeout(startup_wait, wait).await.is_ok() {
            expert_matched = true;
            log::info!(
                "expert publisher on {expert_topic} matched after {:.2} s{}",
                t0.elapsed().as_secs_f64(),
                if rebuilds > 0 {
                    format!(" ({rebuilds} DDS rebuilds)")
                } else {
                    String::new()
                }
            );
        } else if rebuilds < STARTUP_REBUILDS {
            rebuilds += 1;
            // Which of the two it is, for the log: discovery knows the expert's writer but the
            // reader did not match it (the discovery miss), or discovery has not seen it at all
            // (the expert is not up yet, measured under load: 6 s for the Python expert).
            let why = if dds.node.publisher_count(&expert_topic) > 0 {
                "discovered but not matched"
            } else {
                "not discovered"
            };
            log::warn!(
                "no publisher on {expert_topic} matched within {:.1} s ({why}); rebuilding its DDS side ({rebuilds} of {STARTUP_REBUILDS}): a new participant",
                startup_wait.as_secs_f64()
            );
            // Run-time parameter changes so far are applied first: the new node declares them.
            while let Ok((name, v)) = param_rx.try_recv() {
                arb.on_parameter(&name, &v);
                current.insert(name, v);
            }
            let (new, pubs, _) = DdsSide::open(&id, &remaps, node_options(&current))?;
            let old = std::mem::replace(&mut dds, new);
            let old_pubs = out.replace(pubs);
            old.close(old_pubs).await;
        } else {
            log::warn!(
                "no publisher on {expert_topic} matched within {:.1} s after {rebuilds} DDS rebuilds; announcing anyway (the expert's first commands may be missed)",
                startup_wait.as_secs_f64()
            );
            break;
        }
    }
    arb.announce(&mut out);
    let g = arb.gate_config();
    log::info!(
        "{fqn} up: {} -> {} (+ {}); gate {} tau {} k {}; {} mode",
        names.obs,
        names.command,
        names.decision,
        arb.arbiter().gate_name(),
        g.tau,
        g.k,
        mode.as_str()
    );

    // The streams borrow this DDS side: they end before it closes.
    {
        // Publisher pinning (issue 11): the graph, and each input's writer checked against it.
        let graph = super::graph::discovery_subscription(&dds.ctx, &mut dds.node)?;
        let graph_stream = graph.async_stream();
        tokio::pin!(graph_stream);
        let gid = |i: &ros2_client::MessageInfo| i.publisher_gid().to_bytes16();
        // Samples whose permitted node the graph has not named yet, until it does.
        let mut held: std::collections::VecDeque<(super::pinning::Held, [u8; 16])> =
            std::collections::VecDeque::new();
        let obs_stream = dds.obs.async_stream();
        tokio::pin!(obs_stream);
        let novice_stream = dds.novice.async_stream();
        tokio::pin!(novice_stream);
        let expert_stream = dds.expert.async_stream();
        tokio::pin!(expert_stream);
        let episode_stream = dds.episode.async_stream();
        tokio::pin!(episode_stream);
        let mut diag_tick = tokio::time::interval(Duration::from_secs(1));
        diag_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let ctrl_c = super::shutdown_signal();
        tokio::pin!(ctrl_c);
        let mut late_match = Box::pin(dds.expert.wait_for_publisher(&dds.node));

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
                Some(Ok((g, _))) = graph_stream.next(), if !pin.is_empty() => {
                    let (participant, nodes) = super::graph::participant_nodes(&g);
                    pin.on_participant(participant, &nodes);
                    for (h, w) in std::mem::take(&mut held) {
                        if let Some(h) = h.dispatch(&mut pin, &w, &mut arb, &mut out) {
                            held.push_back((h, w));
                        }
                    }
                }
                Some(r) = episode_stream.next() => match r {
                    Ok((ev, i)) if !pin.is_empty() => {
                        if let Some(h) = super::pinning::Held::Episode(ev).dispatch(&mut pin, &gid(&i), &mut arb, &mut out) {
                            super::pinning::hold(&mut held, h, gid(&i));
                        }
                    }
                    Ok((ev, _)) => arb.on_episode(ev, Instant::now(), &mut out),
                    Err(e) => arb.on_malformed("episode event", &e),
                },
                Some(r) = obs_stream.next() => match r {
                    Ok((o, i)) if !pin.is_empty() => {
                        if let Some(h) = super::pinning::Held::Observation(o).dispatch(&mut pin, &gid(&i), &mut arb, &mut out) {
                            super::pinning::hold(&mut held, h, gid(&i));
                        }
                    }
                    Ok((o, _)) => arb.on_observation(o, Instant::now(), &mut out),
                    Err(e) => arb.on_malformed("observation", &e),
                },
                Some(r) = expert_stream.next() => match r {
                    Ok((c, i)) if !pin.is_empty() => {
                        if let Some(h) = super::pinning::Held::Expert(c).dispatch(&mut pin, &gid(&i), &mut arb, &mut out) {
                            super::pinning::hold(&mut held, h, gid(&i));
                        }
                    }
                    Ok((c, _)) => arb.on_expert(c, Instant::now(), &mut out),
                    Err(e) => arb.on_malformed("expert command", &e),
                },
                Some(r) = novice_stream.next() => match r {
                    Ok((c, i)) if !pin.is_empty() => {
                        if let Some(h) = super::pinning::Held::Novice(c).dispatch(&mut pin, &gid(&i), &mut arb, &mut out) {
                            super::pinning::hold(&mut held, h, gid(&i));
                        }
                    }
                    Ok((c, _)) => arb.on_novice(c, Instant::now(), &mut out),
                    Err(e) => arb.on_malformed("novice command", &e),
                },
                _ = sleep => arb.on_deadline(Instant::now(), &mut out),
                Some(t) = train_rx.recv() => arb.on_trained(t, &mut out),
                Some((name, v)) = param_rx.recv() => arb.on_parameter(&name, &v),
                _ = diag_tick.tick() => {
                    arb.on_tick(Instant::now(), &mut out);
                    if !pin.is_empty() {
                        out.diagnostics(DiagnosticArray {
                            header: crate::msgs::Header::now(""),
                            status: vec![pin.diagnostic(&fqn)],
                        });
                    }
                }
                _ = &mut late_match, if !expert_matched => {
                    expert_matched = true;
                    log::warn!(
                        "expert publisher on {expert_topic} matched late, {:.2} s after the node started",
                        t0.elapsed().as_secs_f64()
                    );
                }
            }
        }
    }
    arb.shutdown(Instant::now(), &mut out);
    dds.close(out.pubs).await;
    Ok(())
}
