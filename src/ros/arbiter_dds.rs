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
use super::pinning::{Held, PinnedInputs};
use super::recorder::RecorderTopics;
use super::standard_dds::{StdEvent, StdPublisher, StdSide};
use super::standard_io::{Io, StandardConfig, Tick};
use super::standard_node::StandardFront;
use super::{init_logging, open_node, publisher, qos, subscription, RosError, Spinner};
use crate::arbiter::ExpertMode;
use crate::core::model::Model;
use crate::msgs::{
    ArbiterStatus, Command, Decision, DiagnosticArray, EpisodeEvent, ExpertDeferral, ExpertRequest,
    Handover, Observation, PolicyUpdate,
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
    last_handover: Option<Handover>,
    /// Tags each command for robots without DDS Security (`BAGGER_COMMAND_KEY`).
    mac: Option<crate::security::command_mac::CommandMac>,
}

struct Pubs {
    command: Publisher<Command>,
    decision: Publisher<Decision>,
    status: Publisher<ArbiterStatus>,
    policy: Publisher<PolicyUpdate>,
    diagnostics: Publisher<DiagnosticArray>,
    expert_request: Publisher<ExpertRequest>,
    handover: Publisher<Handover>,
    /// io standard: the command goes out here instead (Float64MultiArray / Twist).
    std_command: Option<StdPublisher>,
    /// learner fleet: `/fleet/queries`, `/fleet/progress`.
    fleet: Option<crate::fleet::arbiter_dds::FleetPubs>,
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
        if let Some(h) = self.last_handover.clone() {
            self.handover(h);
        }
        old
    }
}

impl Outputs for DdsOutputs {
    fn command(&mut self, mut c: Command) {
        if let Some(p) = &self.pubs.std_command {
            p.publish(&c.data);
            return;
        }
        if let Some(Err(e)) = self.mac.as_ref().map(|m| m.sign(&mut c)) {
            log::error!("tagging a command: {e}");
        }
        let (episode, step) = (c.episode, c.step);
        if let Err(e) = self.pubs.command.publish(c) {
            log::error!("publishing a command: {e:?}");
        }
        super::step_trace::command(episode, step);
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
    fn expert_request(&mut self, r: ExpertRequest) {
        if let Err(e) = self.pubs.expert_request.publish(r) {
            log::error!("publishing an expert request: {e:?}");
        }
    }
    fn handover(&mut self, h: Handover) {
        self.last_handover = Some(h.clone());
        if let Err(e) = self.pubs.handover.publish(h) {
            log::error!("publishing the handover: {e:?}");
        }
    }
    fn fleet_query(&mut self, q: crate::msgs::FleetQuery) {
        if let Some(f) = &self.pubs.fleet {
            f.query(q);
        }
    }
    fn fleet_progress(&mut self, p: crate::msgs::FleetProgress) {
        if let Some(f) = &self.pubs.fleet {
            f.progress(p);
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
    /// `expert/deferred`: the fleet's allocator had no expert free (issue 15).
    deferred: Subscription<ExpertDeferral>,
    /// io standard: its subscriptions and services.
    std: Option<StdSide>,
    /// learner fleet: `/fleet/ack`, `/fleet/model`.
    fleet: Option<crate::fleet::arbiter_dds::FleetSubs>,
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
        standard: Option<(&StandardConfig, &str)>,
        pinned: bool,
        fleet: bool,
    ) -> Result<(DdsSide, Pubs, TopicNames), RosError> {
        let (ctx, mut node) = open_node(id, options)?;
        let n = &mut node;
        let (obs_topic, obs) = subscription::<Observation>(
            n,
            id,
            remaps,
            "observation",
            qos::pinned_input(qos::OBSERVATION_DEPTH, pinned),
        )?;
        let (novice_topic, novice) = subscription::<Command>(
            n,
            id,
            remaps,
            "novice/command",
            qos::pinned_input(qos::COMMAND_DEPTH, pinned),
        )?;
        let (expert_topic, expert) = subscription::<Command>(
            n,
            id,
            remaps,
            "expert/command",
            qos::pinned_input(qos::COMMAND_DEPTH, pinned),
        )?;
        let (episode_topic, episode) = subscription::<EpisodeEvent>(
            n,
            id,
            remaps,
            "episode",
            qos::pinned_input(qos::EPISODE_DEPTH, pinned),
        )?;
        let (_, deferred) = subscription::<ExpertDeferral>(
            n,
            id,
            remaps,
            "expert/deferred",
            qos::reliable(qos::COMMAND_DEPTH),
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
        let (_, expert_request) = publisher::<ExpertRequest>(
            n,
            id,
            remaps,
            "expert/request",
            qos::reliable(qos::COMMAND_DEPTH),
        )?;
        let (_, handover) =
            publisher::<Handover>(n, id, remaps, "arbiter/handover", qos::latched())?;
        let (std, std_command) = match standard {
            Some((cfg, frame)) => {
                let (side, p) = StdSide::open(&mut node, id, remaps, cfg, frame)?;
                (Some(side), Some(p))
            }
            None => (None, None),
        };
        let (fleet_pubs, fleet_subs) = match fleet {
            true => crate::fleet::arbiter_dds::open(&mut node, id, remaps)
                .map(|(p, s)| (Some(p), Some(s)))?,
            false => (None, None),
        };
        let spinner = Spinner::start(&mut node)?;
        let side = DdsSide {
            ctx,
            node,
            spinner,
            obs,
            novice,
            expert,
            episode,
            deferred,
            std,
            fleet: fleet_subs,
        };
        let pubs = Pubs {
            command,
            decision,
            status,
            policy,
            diagnostics,
            expert_request,
            handover,
            std_command,
            fleet: fleet_pubs,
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
            deferred,
            std,
            fleet,
        } = self;
        drop((pubs, obs, novice, expert, episode, deferred, std, fleet));
        spinner.stop(node).await;
        drop(ctx);
    }

    /// Resolves once the expert's publisher is matched (its standard topic in io standard).
    fn expert_matched(
        &self,
    ) -> std::pin::Pin<Box<dyn std::future::Future<Output = ()> + Send + '_>> {
        match &self.std {
            Some(s) => s.wait_for_expert(&self.node),
            None => Box::pin(self.expert.wait_for_publisher(&self.node)),
        }
    }
}

/// Runs the arbiter node until Ctrl-C or SIGTERM.
pub async fn run_arbiter(opts: ArbiterOptions) -> Result<(), RosError> {
    let (ros, _) = RosArgs::parse(&opts.argv)?;
    init_logging(ros.log_level.as_deref());
    // The arbiter receives no PolicyUpdate: every sample it reads fits the lower limit (a
    // Command or Observation at the decoders' 65 536 elements is 512 KiB).
    let id = NodeIdentity::new(&ros, NODE_NAME);
    let fqn = id.fully_qualified_name();
    let specs = param_specs();
    let params = ParamSet::load(&specs, &ros.params, &fqn)?;
    for (name, origin) in &params.ignored {
        log::warn!("{origin}: {name} is not a parameter of {NODE_NAME}; ignored");
    }
    let settings = Settings::from_params(&params)?;
    let allow_runtime = settings.allow_runtime_params;
    let mut pins = super::pinning::Pinning::parse(&settings.pinned_publishers)
        .map(PinnedInputs::new)
        .map_err(|e| RosError::Config(format!("pinned_publishers: {e}")))?;
    // The in-process novice: nobody publishes novice/command, so with pinning on nobody may.
    if !pins.is_empty() && settings.novice_in_process {
        pins.deny("novice/command");
    }
    // learner fleet: the FleetModel is as large as a PolicyUpdate.
    let fleet = settings.fleet.enabled;
    super::limit_message_sizes(if fleet {
        super::MAX_POLICY_SAMPLE_BYTES
    } else {
        super::MAX_SAMPLE_BYTES
    });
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
    let standard_cfg = (settings.standard.io == Io::Standard).then(|| settings.standard.clone());
    let frame_id = settings.frame_id.clone();
    let std_args = standard_cfg.as_ref().map(|c| (c, frame_id.as_str()));
    let (mut dds, pubs, names) = DdsSide::open(
        &id,
        &remaps,
        node_options(&current),
        std_args,
        !pins.is_empty(),
        fleet,
    )?;
    let std_names = dds.std.as_ref().map(|s| s.names.clone());
    let queries_topic = id.resolve(QUERIES_TOPIC, &remaps)?;

    let record_dir = opts
        .resume
        .clone()
        .or_else(|| opts.record_dir.clone())
        .or_else(|| settings.record_dir.clone());
    let startup_wait = settings.startup_wait;
    let on_demand = settings.expert_mode == ExpertMode::OnDemand;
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
        last_handover: None,
        mac: crate::security::command_mac::CommandMac::from_env()?,
    };
    arb.start(&mut out);
    let expert_topic = match &std_names {
        // The order of StdSide::names: state, novice, expert, ...
        Some(n) => n.get(2).cloned().unwrap_or_default(),
        None => names.expert.clone(),
    };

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
        // On demand, the expert's reader of the requests too: a request sent before that
        // match is lost, and the arbiter would fall back on that step.
        let wait_publisher = dds.expert_matched();
        let wait_reader = out.pubs.expert_request.wait_for_subscription(&dds.node);
        let wait = async move {
            wait_publisher.await;
            if on_demand {
                wait_reader.await;
            }
        };
        if tokio::time::timeout(startup_wait, wait).await.is_ok() {
            expert_matched = true;
            log::info!(
                "expert publisher on {expert_topic} matched{} after {:.2} s{}",
                if on_demand {
                    " (and its expert/request reader)"
                } else {
                    ""
                },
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
            let (new, pubs, _) = DdsSide::open(
                &id,
                &remaps,
                node_options(&current),
                std_args,
                !pins.is_empty(),
                fleet,
            )?;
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
    let mut front = standard_cfg.map(|c| StandardFront::new(c, &arb));
    if let Some(n) = &std_names {
        log::info!("io standard: {}", n.join(", "));
    }
    let g = arb.gate_config();
    log::info!(
        "{fqn} up: {} -> {} (+ {}); gate {} tau {} k {}; {} mode; expert {}",
        names.obs,
        names.command,
        names.decision,
        arb.arbiter().gate_name(),
        g.tau,
        g.k,
        mode.as_str(),
        if on_demand { "on demand" } else { "streamed" },
    );

    // The streams borrow this DDS side: they end before it closes.
    {
        // Publisher pinning (issue 11): the graph, and each input's writer checked against it.
        let graph = super::graph::discovery_subscription(&dds.ctx, &mut dds.node)?;
        let graph_stream = graph.async_stream();
        tokio::pin!(graph_stream);
        let obs_stream = dds.obs.async_stream();
        tokio::pin!(obs_stream);
        let novice_stream = dds.novice.async_stream();
        tokio::pin!(novice_stream);
        let expert_stream = dds.expert.async_stream();
        tokio::pin!(expert_stream);
        let deferred_stream = dds.deferred.async_stream();
        tokio::pin!(deferred_stream);
        let episode_stream = dds.episode.async_stream();
        tokio::pin!(episode_stream);
        let mut diag_tick = tokio::time::interval(Duration::from_secs(1));
        diag_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let ctrl_c = super::shutdown_signal();
        tokio::pin!(ctrl_c);
        let mut late_match = dds.expert_matched();
        // io standard: its inputs as one stream, and the control timer (tick: timer).
        let mut std_events = dds.std.as_ref().map(|s| s.events());
        let timer_period = front
            .as_ref()
            .filter(|f| f.config().tick == Tick::Timer)
            .map(|f| f.config().control_period);
        let mut control = tokio::time::interval(timer_period.unwrap_or(Duration::from_secs(3600)));
        control.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut fleet_ack = dds.fleet.as_ref().map(|f| Box::pin(f.ack.async_stream()));
        let mut fleet_model = dds.fleet.as_ref().map(|f| Box::pin(f.model.async_stream()));

        // The step deadline on a finer timer than tokio's 1 ms wheel (src/ros/deadline_timer.rs);
        // tokio's sleep stays beside it.
        let fine = super::deadline_timer::DeadlineTimer::start();
        loop {
            let deadline = arb.next_deadline();
            if let Some(t) = &fine {
                t.set(deadline);
            }
            let sleep = async {
                match deadline {
                    Some(d) => {
                        let coarse = tokio::time::sleep_until(tokio::time::Instant::from_std(d));
                        match &fine {
                            Some(t) => tokio::select! { _ = coarse => {}, _ = t.fired() => {} },
                            None => coarse.await,
                        }
                    }
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                biased;
                _ = &mut ctrl_c => break,
                // Episode events first: a START ready together with its first observation is
                // handled before it.
                Some(Ok((g, _))) = graph_stream.next(), if !pins.is_empty() => {
                    let (participant, nodes) = super::graph::participant_nodes(&g);
                    for h in pins.on_participant(participant, &nodes) {
                        deliver(h, front.as_mut(), &mut arb, &mut out);
                    }
                }
                Some(ev) = next_std(&mut std_events) => {
                    if let (Some(f), Some(side)) = (front.as_mut(), dds.std.as_ref()) {
                        on_std_event(f, side, &mut arb, ev, &mut out);
                    }
                }
                _ = control.tick(), if timer_period.is_some() => {
                    if let Some(f) = front.as_mut() {
                        f.on_timer(&mut arb, Instant::now(), &mut out);
                    }
                }
                Some(r) = episode_stream.next() => match r {
                    Ok((ev, i)) => pinned(&mut pins, Held::Episode(ev), &i, front.as_mut(), &mut arb, &mut out),
                    Err(e) => arb.on_malformed("episode event", &e),
                },
                // Commands before observations: after a stall (a descheduled process), a
                // backlog of observations read first closed each open step before its
                // commands, already received, were read (measured: 12 % fallbacks at 500 Hz,
                // benches/latency). Commands for steps not observed yet wait in the early buffer.
                Some(r) = expert_stream.next() => match r {
                    Ok((c, i)) => pinned(&mut pins, Held::Expert(c), &i, front.as_mut(), &mut arb, &mut out),
                    Err(e) => arb.on_malformed("expert command", &e),
                },
                Some(r) = deferred_stream.next() => match r {
                    Ok((d, _)) => arb.on_expert_deferred(d, Instant::now(), &mut out),
                    Err(e) => arb.on_malformed("expert deferral", &e),
                },
                Some(r) = novice_stream.next() => match r {
                    Ok((c, i)) => pinned(&mut pins, Held::Novice(c), &i, front.as_mut(), &mut arb, &mut out),
                    Err(e) => arb.on_malformed("novice command", &e),
                },
                Some(r) = obs_stream.next() => match r {
                    Ok((o, i)) => pinned(&mut pins, Held::Observation(o), &i, front.as_mut(), &mut arb, &mut out),
                    Err(e) => arb.on_malformed("observation", &e),
                },
                _ = sleep => match front.as_mut() {
                    Some(f) => f.on_deadline(&mut arb, Instant::now(), &mut out),
                    None => arb.on_deadline(Instant::now(), &mut out),
                },
                Some(t) = train_rx.recv() => arb.on_trained(t, &mut out),
                Some(r) = crate::fleet::arbiter_dds::next_of(&mut fleet_ack) => match r {
                    Ok((a, _)) => arb.on_fleet_ack(a, &mut out),
                    Err(e) => arb.on_malformed("fleet ack", &e),
                },
                Some(r) = crate::fleet::arbiter_dds::next_of(&mut fleet_model) => match r {
                    Ok((m, _)) => arb.on_fleet_model(m, &mut out),
                    Err(e) => arb.on_malformed("fleet model", &e),
                },
                Some((name, v)) = param_rx.recv() => arb.on_parameter(&name, &v),
                _ = diag_tick.tick() => {
                    arb.on_tick(Instant::now(), &mut out);
                    if !pins.is_empty() {
                        out.diagnostics(DiagnosticArray {
                            header: crate::msgs::Header::now(""),
                            status: vec![pins.diagnostic(&fqn)],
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
    super::step_trace::dump();
    dds.close(out.pubs).await;
    Ok(())
}

/// One input sample through publisher pinning: delivered, held until the graph names its
/// permitted node, or dropped (counted).
fn pinned(
    pins: &mut PinnedInputs,
    h: Held,
    info: &ros2_client::MessageInfo,
    front: Option<&mut StandardFront>,
    arb: &mut ArbiterNode,
    out: &mut DdsOutputs,
) {
    super::step_trace::input(&h, info);
    if let Some(h) = pins.on_sample(h, info.publisher_gid().to_bytes16()) {
        deliver(h, front, arb, out);
    }
}

/// An accepted input sample to the node (an episode event through the io-standard front).
fn deliver(
    h: Held,
    front: Option<&mut StandardFront>,
    arb: &mut ArbiterNode,
    out: &mut DdsOutputs,
) {
    let now = Instant::now();
    match h {
        Held::Episode(ev) => match front {
            Some(f) => f.on_episode(arb, ev, now, out),
            None => arb.on_episode(ev, now, out),
        },
        Held::Observation(o) => arb.on_observation(o, now, out),
        Held::Expert(c) => arb.on_expert(c, now, out),
        Held::Novice(c) => arb.on_novice(c, now, out),
    }
}

/// The next io-standard input (never, in bagger io).
async fn next_std<S: futures::Stream<Item = StdEvent> + Unpin>(
    s: &mut Option<S>,
) -> Option<StdEvent> {
    match s {
        Some(s) => s.next().await,
        None => std::future::pending().await,
    }
}

/// One io-standard input to the front; a service request is answered at once.
fn on_std_event(
    f: &mut StandardFront,
    side: &StdSide,
    arb: &mut ArbiterNode,
    ev: StdEvent,
    out: &mut DdsOutputs,
) {
    let now = Instant::now();
    match ev {
        StdEvent::State(s, sent) => f.on_state(arb, s, sent, now, out),
        StdEvent::Novice(d, sent) => f.on_novice(arb, d, sent, now, out),
        StdEvent::Expert(d, sent) => f.on_expert(arb, d, sent, now, out),
        StdEvent::Lock(b) => f.on_lock(b, now),
        StdEvent::Return(r) => f.on_return(r),
        StdEvent::StartEpisode(id) => {
            let a = f.start_episode(arb, now, out);
            log::debug!("start_episode: {}", a.message);
            side.answer(true, id, a);
        }
        StdEvent::EndEpisode(id) => {
            let a = f.end_episode(arb, now, out);
            log::debug!("end_episode: {}", a.message);
            side.answer(false, id, a);
        }
        StdEvent::Malformed(what, e) => arb.on_malformed(what, &e),
    }
}
