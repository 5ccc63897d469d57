//! `bagger learner` on DDS: the thin wrapper around [`LearnerNode`], as
//! [`crate::ros::arbiter_dds`] is around the arbiter's. One tokio task owns the node and turns
//! each subscription and timer into one event call; retrains run on the blocking pool.
//! Queries that arrive together are handed over as one batch (one fsync).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use futures::{FutureExt, StreamExt};
use ros2_client::{NodeOptions, Publisher};
use tokio::sync::mpsc;

use super::learner_node::{LearnerInit, LearnerNode, Outputs};
use super::learner_params::{load_sources, NODE_NAME};
use crate::msgs::{FleetAck, FleetModel, FleetProgress, FleetQuery};
use crate::ros::arbiter_node::{TrainJob, TrainResult};
use crate::ros::args::{NodeIdentity, RosArgs};
use crate::ros::{init_logging, open_node, publisher, qos, subscription, RosError, Spinner};

/// What `bagger learner` was asked to do.
#[derive(Debug, Clone, Default)]
pub struct LearnerOptions {
    /// The bag directory (overrides `record_dir`).
    pub record_dir: Option<PathBuf>,
    /// The command line (its `--ros-args` blocks are read).
    pub argv: Vec<String>,
}

struct DdsOutputs {
    ack: Publisher<FleetAck>,
    model: Publisher<FleetModel>,
    trained: mpsc::UnboundedSender<TrainResult>,
}

impl Outputs for DdsOutputs {
    fn ack(&mut self, a: FleetAck) {
        if let Err(e) = self.ack.publish(a) {
            log::warn!("publishing the fleet ack: {e:?}");
        }
    }
    fn model(&mut self, m: FleetModel) {
        let v = m.model_version;
        if let Err(e) = self.model.publish(m) {
            log::error!("publishing fleet model {v}: {e:?}");
        }
    }
    fn train(&mut self, job: TrainJob) {
        let tx = self.trained.clone();
        tokio::task::spawn_blocking(move || {
            let _ = tx.send(job.run());
        });
    }
}

/// The most queries handed to the node as one batch.
const BATCH: usize = 1000;

/// Runs the learner until Ctrl-C or SIGTERM.
pub async fn run_learner(opts: LearnerOptions) -> Result<(), RosError> {
    let (ros, _) = RosArgs::parse(&opts.argv)?;
    init_logging(ros.log_level.as_deref());
    // It publishes models and receives queries and progress only.
    crate::ros::limit_message_sizes(crate::ros::MAX_SAMPLE_BYTES);
    let id = NodeIdentity::new(&ros, NODE_NAME);
    let fqn = id.fully_qualified_name();
    let (params, settings) = load_sources(&ros.params, &id)?;
    for (name, origin) in &params.ignored {
        log::warn!("{origin}: {name} is not a parameter of {NODE_NAME}; ignored");
    }
    let record_dir = opts
        .record_dir
        .clone()
        .or_else(|| settings.task.record_dir.clone());
    if record_dir.is_none() {
        log::warn!("no record_dir: the fleet's D is not recorded, and a restart loses it");
    }
    let robots = settings.robots;
    let mode = settings.task.arbiter.mode;
    let mut node = LearnerNode::new(LearnerInit {
        settings,
        record_dir,
    })?;

    let mut options = NodeOptions::new().enable_rosout(true);
    for (name, v) in params.iter() {
        options = options.declare_parameter(name, v.clone());
    }
    let (ctx, mut dds) = open_node(&id, options)?;
    let remaps = &ros.remaps;
    let (_, queries) = subscription::<FleetQuery>(
        &mut dds,
        &id,
        remaps,
        super::QUERIES_TOPIC,
        qos::reliable(super::QUERIES_DEPTH),
    )?;
    let (_, progress) = subscription::<FleetProgress>(
        &mut dds,
        &id,
        remaps,
        super::PROGRESS_TOPIC,
        qos::reliable(super::PROGRESS_DEPTH),
    )?;
    let (_, ack) = publisher::<FleetAck>(&mut dds, &id, remaps, super::ACK_TOPIC, qos::latched())?;
    let (_, model) =
        publisher::<FleetModel>(&mut dds, &id, remaps, super::MODEL_TOPIC, qos::latched())?;
    let spinner = Spinner::start(&mut dds)?;
    let (train_tx, mut train_rx) = mpsc::unbounded_channel::<TrainResult>();
    let mut out = DdsOutputs {
        ack,
        model,
        trained: train_tx,
    };
    node.start(Instant::now(), &mut out);
    log::info!(
        "{fqn} up: {} robots, {} mode; {} -> {}, {}",
        robots,
        mode.as_str(),
        super::QUERIES_TOPIC,
        super::MODEL_TOPIC,
        super::ACK_TOPIC
    );
    {
        let q_stream = queries.async_stream();
        tokio::pin!(q_stream);
        let p_stream = progress.async_stream();
        tokio::pin!(p_stream);
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let ctrl_c = crate::ros::shutdown_signal();
        tokio::pin!(ctrl_c);
        let mut malformed = 0u64;
        loop {
            tokio::select! {
                biased;
                _ = &mut ctrl_c => break,
                Some(t) = train_rx.recv() => node.on_trained(t, Instant::now(), &mut out),
                // Queries before progress: an END's queries were sent before it.
                Some(r) = q_stream.next() => {
                    let mut received = vec![r];
                    // What has arrived with it, without waiting: one fsync for all.
                    while received.len() < BATCH {
                        match q_stream.next().now_or_never() {
                            Some(Some(r)) => received.push(r),
                            _ => break,
                        }
                    }
                    let mut batch = Vec::with_capacity(received.len());
                    for r in received {
                        match r {
                            Ok((q, _)) => batch.push(q),
                            Err(e) => {
                                malformed += 1;
                                if malformed % 100 == 1 {
                                    log::warn!("unreadable fleet query ({malformed} so far): {e:?}");
                                }
                            }
                        }
                    }
                    node.on_queries(batch, Instant::now(), &mut out);
                }
                Some(r) = p_stream.next() => match r {
                    Ok((p, _)) => node.on_progress(p, Instant::now(), &mut out),
                    Err(e) => log::warn!("unreadable fleet progress: {e:?}"),
                },
                _ = tick.tick() => node.on_tick(Instant::now(), &mut out),
            }
        }
    }
    node.shutdown();
    drop((queries, progress, out));
    spinner.stop(dds).await;
    drop(ctx);
    Ok(())
}
