//! `bagger arbiter`: the ROS 2 node around [`crate::arbiter::Arbiter`].
//!
//! One tokio task owns the arbiter, the data set and the recorder, and reacts to observations,
//! commands, episode events, finished retrains, parameter changes, step deadlines and the 1 Hz
//! diagnostics tick. Retraining runs on the blocking pool (`spawn_blocking`), never on that
//! task; its model is swapped in by replacing one `Arc<Model>` between two messages, so a step
//! sees either the old model or the new one, never a half-trained one.
//!
//! Per decided step the node publishes the `command` first, then records the query (if any) and
//! fsyncs it, then publishes the `decision` that acknowledges it.
//!
//! Its parameters are declared in [`super::arbiter_params`].

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures::StreamExt;
use ros2_client::{NodeOptions, ParameterValue, Publisher};
use tokio::sync::mpsc;

use super::arbiter_params::{check_runtime, param_specs, Settings};
use super::args::{NodeIdentity, RosArgs};
use super::diagnostics::{self, RecordingState, Snapshot};
use super::params::ParamSet;
use super::recorder::{Recorder, RecorderTopics};
use super::{init_logging, open_node, publisher, qos, subscription, RosError, Spinner};
use crate::arbiter::kmode::{self, KChoice};
use crate::arbiter::{Arbiter, Counters, EpisodeStats, Mode, Outcome};
use crate::core::dataset::Dataset;
use crate::core::gate::build_gate;
use crate::core::learner::Learner;
use crate::core::model::Model;
use crate::msgs::{
    ArbiterStatus, Command, Decision, DiagnosticArray, EpisodeEvent, Header, Observation,
    PolicyUpdate, Source,
};
use crate::record::{read_queries, QUERIES_TOPIC};

/// Default node name.
pub const NODE_NAME: &str = "bagger_arbiter";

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

struct TrainResult {
    result: Result<(Model, KChoice), String>,
    took: Duration,
    data_len: usize,
}

struct EpisodeLog {
    episode: u32,
    episode_return: Option<f64>,
    stats: EpisodeStats,
}

/// Runs the arbiter node until Ctrl-C.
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
    let (_, episode_sub) = subscription::<EpisodeEvent>(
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

    // D, from the recording being resumed.
    let obs_dim = settings.arbiter.obs_dim;
    let act_dim = settings.arbiter.bounds.dim();
    let mut data = Dataset::new(obs_dim, act_dim);
    let mut next_version: u64 = 1;
    let mut prior_files = Vec::new();
    let mut queries_total: u64 = 0;
    if let Some(dir) = &opts.resume {
        let (qs, bag) = read_queries(dir)?;
        let mut skipped = 0usize;
        for q in &qs {
            next_version = next_version.max(q.model_version + 1);
            if data.push(&q.observation, &q.expert_action).is_err() {
                skipped += 1;
            }
        }
        queries_total = data.len() as u64;
        log::info!(
            "resumed {} queries from {} ({} files{}{})",
            data.len(),
            dir.display(),
            bag.files.len(),
            if bag.files.iter().any(|f| f.truncated) {
                ", one cut off by a crash"
            } else {
                ""
            },
            if skipped > 0 {
                format!(", {skipped} of the wrong size skipped")
            } else {
                String::new()
            },
        );
        prior_files = bag.files;
    }

    // Recording.
    let record_dir = opts
        .resume
        .clone()
        .or_else(|| opts.record_dir.clone())
        .or_else(|| settings.record_dir.clone());
    let mut rec = Recorder::new(
        RecorderTopics {
            queries: queries_topic,
            decisions: decision_topic.clone(),
            observation: obs_topic.clone(),
            novice: novice_topic,
            expert: expert_topic.clone(),
        },
        settings.record_decisions,
        settings.record_inputs,
    );
    if let Some(dir) = &record_dir {
        rec.open(dir, prior_files);
    }

    let gate = build_gate(&settings.gate).map_err(|e| RosError::Config(e.to_string()))?;
    let mut arb = Arbiter::new(settings.arbiter.clone(), gate);
    let mut gate_cfg = settings.gate.clone();
    // The `k` parameter; in calibrated mode the gate uses the calibrated k once there is one.
    let mut fixed_k = settings.k;
    let mut k_calibrated = false;
    let mut k_source = "parameter".to_owned();

    if let Some(path) = &opts.model {
        let m =
            Model::load(path).map_err(|e| RosError::Model(format!("{}: {e}", path.display())))?;
        if m.obs_dim() != obs_dim || m.act_dim() != act_dim {
            return Err(RosError::Model(format!(
                "{}: model is {}->{}, the parameters say {obs_dim}->{act_dim}",
                path.display(),
                m.obs_dim(),
                m.act_dim()
            )));
        }
        next_version = next_version.max(m.version + 1);
        log::info!("model version {} from {}", m.version, path.display());
        publish_policy(&policy_pub, &m);
        arb.set_model(Some(Arc::new(m)));
    }

    let learner = Arc::new(Learner::new(settings.learner.clone()));
    let (train_tx, mut train_rx) = mpsc::unbounded_channel::<TrainResult>();
    let mut training = false;
    let mut train_again = false;
    let mut waiting_logs: Vec<EpisodeLog> = Vec::new();
    let mut last_episode_processed: i64 = -1;
    let mut last_retrain_s = 0.0;
    let seed = settings.arbiter.seed;
    let mode = settings.arbiter.mode;

    let start_training = |data: &Dataset, version: u64, training: &mut bool| {
        *training = true;
        let d = data.clone();
        let l = Arc::clone(&learner);
        let tx = train_tx.clone();
        let train_seed = crate::core::rng::derive(seed, version);
        let k_mode = settings.k_mode;
        tokio::task::spawn_blocking(move || {
            let t0 = Instant::now();
            let result =
                kmode::train(&l, &d, version, train_seed, seed, k_mode).map_err(|e| e.to_string());
            let _ = tx.send(TrainResult {
                result,
                took: t0.elapsed(),
                data_len: d.len(),
            });
        });
    };
    if data.len() >= settings.learner.min_samples.max(2) && arb.model().is_none() {
        log::info!("training on the {} resumed queries", data.len());
        start_training(&data, next_version, &mut training);
    }

    let status =
        |arb: &Arbiter, lep: i64, d: usize, qt: u64, rs: f64, rec: &Recorder| ArbiterStatus {
            header: Header::now(&settings.frame_id),
            model_version: arb.model_version(),
            last_episode_processed: lep,
            dataset_size: d as u64,
            queries_total: qt,
            last_retrain_s: rs,
            gate: arb.gate_name().to_owned(),
            predictor: settings.predictor.clone(),
            recording_ok: !matches!(rec.state, RecordingState::Failed { .. }),
        };
    // The sim starts a lockstep run on this latched status. Announce it once the expert's
    // publisher is matched: commands the expert sends before that match are lost (volatile
    // topic), and the arbiter would fall back on those steps (seen: 5 steps of a Hopper
    // run's first episode).
    let wait = settings.startup_wait;
    if !wait.is_zero() {
        let t0 = Instant::now();
        // Event-driven (the spinner feeds it); polling get_publisher_count logs an ERROR while
        // the node does not know its own reader yet.
        match tokio::time::timeout(wait, expert_sub.wait_for_publisher(&node)).await {
            Ok(()) => log::info!(
                "expert publisher on {expert_topic} matched after {:.2} s",
                t0.elapsed().as_secs_f64()
            ),
            Err(_) => log::warn!(
                "no publisher on {expert_topic} matched within {:.1} s; announcing anyway (the expert's first commands may be missed)",
                wait.as_secs_f64()
            ),
        }
    }
    publish_status(
        &status_pub,
        status(
            &arb,
            last_episode_processed,
            data.len(),
            queries_total,
            0.0,
            &rec,
        ),
    );
    log::info!(
        "{fqn} up: {obs_topic} -> {cmd_topic} (+ {decision_topic}); gate {} tau {} k {} ({}); {} mode",
        arb.gate_name(),
        gate_cfg.tau,
        gate_cfg.k,
        settings.k_mode.as_str(),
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
    let mut prev_counters = Counters::default();
    let mut last_source: Option<Source> = None;
    let mut last_obs: Option<Instant> = None;
    let mut last_novice: Option<Instant> = None;
    let mut last_expert: Option<Instant> = None;
    let mut malformed: u64 = 0;
    let mut last_latency: Option<Duration> = None;
    let mut max_latency = Duration::ZERO;
    let ctrl_c = super::shutdown_signal();
    tokio::pin!(ctrl_c);

    // Sends one step's outcome: command, then the query on disk, then the decision.
    let emit = |o: Outcome,
                rec: &mut Recorder,
                data: &mut Dataset,
                queries_total: &mut u64,
                last_source: &mut Option<Source>| {
        let mut cmd = o.command;
        let mut decision = o.decision;
        if !settings.frame_id.is_empty() {
            cmd.header.frame_id = settings.frame_id.clone();
            decision.header.frame_id = settings.frame_id.clone();
        }
        if let Err(e) = cmd_pub.publish(cmd) {
            log::error!("publishing a command: {e:?}");
        }
        if let Some(q) = &o.query {
            rec.query(q);
            if let Err(e) = data.push(&q.observation, &q.expert_action) {
                log::warn!("query not added to D: {e}");
            }
            *queries_total += 1;
        }
        rec.decision(&decision);
        *last_source = Source::from_code(decision.source);
        if let Err(e) = decision_pub.publish(decision) {
            log::error!("publishing a decision: {e:?}");
        }
        o.latency
    };

    loop {
        let deadline = arb.next_deadline();
        let sleep = async {
            match deadline {
                Some(d) => tokio::time::sleep_until(tokio::time::Instant::from_std(d)).await,
                None => std::future::pending().await,
            }
        };
        let mut outs: Vec<Outcome> = Vec::new();
        tokio::select! {
            biased;
            _ = &mut ctrl_c => break,
            Some(r) = obs_stream.next() => match r {
                Ok((o, _)) => {
                    let now = Instant::now();
                    last_obs = Some(now);
                    rec.observation(&o);
                    outs = arb.on_observation(o, now);
                }
                Err(e) => { malformed += 1; log::warn!("unreadable observation: {e:?}"); }
            },
            Some(r) = expert_stream.next() => match r {
                Ok((c, _)) => {
                    let now = Instant::now();
                    last_expert = Some(now);
                    rec.expert(&c);
                    outs.extend(arb.on_expert(c, now));
                }
                Err(e) => { malformed += 1; log::warn!("unreadable expert command: {e:?}"); }
            },
            Some(r) = novice_stream.next() => match r {
                Ok((c, _)) => {
                    let now = Instant::now();
                    last_novice = Some(now);
                    rec.novice(&c);
                    outs.extend(arb.on_novice(c, now));
                }
                Err(e) => { malformed += 1; log::warn!("unreadable novice command: {e:?}"); }
            },
            _ = sleep => outs.extend(arb.poll(Instant::now())),
            Some(r) = episode_stream.next() => match r {
                Ok((ev, _)) if ev.kind == EpisodeEvent::START => outs = arb.start_episode(ev.episode),
                Ok((ev, _)) if ev.kind == EpisodeEvent::END => {
                    let (o, stats) = arb.end_episode(ev.episode, Instant::now());
                    for x in o {
                        let l = emit(x, &mut rec, &mut data, &mut queries_total, &mut last_source);
                        last_latency = Some(l);
                    }
                    rec.checkpoint();
                    waiting_logs.push(EpisodeLog { episode: ev.episode, episode_return: Some(ev.episode_return), stats });
                    let processed = ev.episode as i64;
                    if data.len() < settings.learner.min_samples.max(2) || settings.gate.gate == crate::core::gate::GateKind::ExpertOnly && !settings.gate.expert_label {
                        // Nothing to learn from.
                        last_episode_processed = last_episode_processed.max(processed);
                        flush_logs(&mut waiting_logs, arb.model_version(), gate_cfg.k, None);
                        publish_status(&status_pub, status(&arb, last_episode_processed, data.len(), queries_total, last_retrain_s, &rec));
                    } else {
                        if mode == Mode::Realtime {
                            last_episode_processed = last_episode_processed.max(processed);
                            publish_status(&status_pub, status(&arb, last_episode_processed, data.len(), queries_total, last_retrain_s, &rec));
                        }
                        if training {
                            train_again = true;
                        } else {
                            start_training(&data, next_version, &mut training);
                        }
                    }
                }
                Ok(_) => log::warn!("episode event of unknown kind"),
                Err(e) => { malformed += 1; log::warn!("unreadable episode event: {e:?}"); }
            },
            Some(t) = train_rx.recv() => {
                training = false;
                last_retrain_s = t.took.as_secs_f64();
                match t.result {
                    Ok((m, choice)) => {
                        log::debug!("model {} trained on {} samples in {:.3} s", m.version, t.data_len, last_retrain_s);
                        next_version = m.version + 1;
                        // The k that gates with this model, swapped with it between two messages.
                        let k_new = choice.k(fixed_k);
                        k_source = match &choice {
                            KChoice::Fixed => "parameter".to_owned(),
                            KChoice::Calibrated { calibration: c, .. } => format!(
                                "calibrated for model {}: target miss rate {}, {} held-out residuals (rank {}), raw k {:.4}",
                                m.version, c.alpha, c.n, c.rank, c.k
                            ),
                            KChoice::NotCalibrated { why, held_out } => {
                                log::warn!("k not calibrated for model {} ({held_out} samples held out): {why}; k = {fixed_k}", m.version);
                                format!("parameter (not calibrated: {why})")
                            }
                        };
                        k_calibrated = matches!(choice, KChoice::Calibrated { .. });
                        if k_new != gate_cfg.k {
                            let mut g = gate_cfg.clone();
                            g.k = k_new;
                            match build_gate(&g) {
                                Ok(gate) => {
                                    log::info!("k = {k_new:.4} ({k_source})");
                                    arb.set_gate(gate, g.tau);
                                    gate_cfg = g;
                                }
                                Err(e) => log::error!("k = {k_new} refused by the gate: {e}; keeping k = {}", gate_cfg.k),
                            }
                        }
                        publish_policy(&policy_pub, &m);
                        arb.set_model(Some(Arc::new(m)));
                    }
                    Err(e) => log::error!("retraining on {} samples failed: {e}; keeping model {}", t.data_len, arb.model_version()),
                }
                if let Some(last) = waiting_logs.iter().map(|l| l.episode as i64).max() {
                    last_episode_processed = last_episode_processed.max(last);
                }
                flush_logs(&mut waiting_logs, arb.model_version(), gate_cfg.k, Some(t.took));
                if train_again {
                    train_again = false;
                    start_training(&data, next_version, &mut training);
                }
                if !training || mode == Mode::Realtime {
                    publish_status(&status_pub, status(&arb, last_episode_processed, data.len(), queries_total, last_retrain_s, &rec));
                }
            },
            Some((name, v)) = param_rx.recv() => {
                let mut g = gate_cfg.clone();
                match (name.as_str(), &v) {
                    ("tau", ParameterValue::Double(x)) => g.tau = *x,
                    ("k", ParameterValue::Double(x)) => {
                        fixed_k = *x;
                        if k_calibrated {
                            log::info!("k = {x}: the fixed k; the calibrated k {} stays in use until a retrain", gate_cfg.k);
                            continue;
                        }
                        g.k = *x
                    }
                    _ => continue, // declarations at start-up: nothing changes
                }
                if g == gate_cfg {
                    continue;
                }
                match build_gate(&g) {
                    Ok(gate) => {
                        log::info!("{name} = {v:?}: gate rebuilt");
                        arb.set_gate(gate, g.tau);
                        gate_cfg = g;
                    }
                    Err(e) => log::error!("{name} = {v:?} refused by the gate: {e}"),
                }
            },
            _ = diag_tick.tick() => {
                let now = Instant::now();
                let rec_state = rec.state.clone();
                let snap = Snapshot {
                    node_fqn: &fqn,
                    counters: arb.counters(),
                    previous: &prev_counters,
                    last_source,
                    model_version: arb.model_version(),
                    dataset_size: data.len(),
                    retraining: training,
                    gate: arb.gate_name(),
                    tau: gate_cfg.tau,
                    k: gate_cfg.k,
                    k_mode: settings.k_mode.as_str(),
                    k_source: &k_source,
                    observation_age: last_obs.map(|t| now - t),
                    novice_age: last_novice.map(|t| now - t),
                    expert_age: last_expert.map(|t| now - t),
                    malformed_messages: malformed,
                    recording: &rec_state,
                    last_latency,
                    max_latency: (max_latency > Duration::ZERO).then_some(max_latency),
                };
                if let Err(e) = diag_pub.publish(diagnostics::build(&snap)) {
                    log::warn!("publishing diagnostics: {e:?}");
                }
                prev_counters = arb.counters().clone();
            },
        }
        for o in outs {
            let l = emit(o, &mut rec, &mut data, &mut queries_total, &mut last_source);
            last_latency = Some(l);
            max_latency = max_latency.max(l);
        }
    }
    if let Some(o) = arb.flush(Instant::now()) {
        emit(o, &mut rec, &mut data, &mut queries_total, &mut last_source);
    }
    rec.close();
    log::info!(
        "stopped after {} steps, {} queries",
        arb.counters().steps,
        queries_total
    );
    spinner.stop(node).await;
    Ok(())
}

fn flush_logs(logs: &mut Vec<EpisodeLog>, version: u64, k: f64, retrain: Option<Duration>) {
    for l in logs.drain(..) {
        log::info!(
            "episode {:>4}  return {:>9}  steps {:>5}  queries {:>4}  expert share {:>5.1}%  fallback {:>3}  retrain {:>7}  model v{}  k {:.3}",
            l.episode,
            l.episode_return.map_or("-".to_owned(), |r| format!("{r:.2}")),
            l.stats.steps,
            l.stats.queries,
            100.0 * l.stats.expert_share(),
            l.stats.fallback,
            retrain.map_or("-".to_owned(), |d| format!("{:.3}s", d.as_secs_f64())),
            version,
            k,
        );
    }
}

fn publish_status(p: &Publisher<ArbiterStatus>, s: ArbiterStatus) {
    if let Err(e) = p.publish(s) {
        log::error!("publishing the status: {e:?}");
    }
}

fn publish_policy(p: &Publisher<PolicyUpdate>, m: &Model) {
    match m.novice.to_bytes() {
        Ok(bytes) => {
            let u = PolicyUpdate {
                header: Header::now(""),
                model_version: m.version,
                format: PolicyUpdate::FORMAT_SAFETENSORS_V1.to_owned(),
                model: bytes,
            };
            if let Err(e) = p.publish(u) {
                log::error!("publishing policy {}: {e:?}", m.version);
            }
        }
        Err(e) => log::error!("serialising policy {}: {e}", m.version),
    }
}
