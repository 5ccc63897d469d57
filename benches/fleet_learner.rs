//! The fleet learner at scale (`benches/fleet_learner.sh`): `LearnerNode` (the node
//! `bagger learner` runs, without DDS) with the Reacher task's parameters
//! (`config/reacher.yaml`: novice 16-16, psi MC dropout 16-16), fed the queries of `ROBOTS`
//! robots in batches of 100 (each batch written and fsynced to a real MCAP bag, as on DDS),
//! then one lockstep round: the retrain on the whole fleet D and the FleetModel it broadcasts.
//!
//! Per |D| of `FLEET_SIZES` (default `1000,10000,100000`): ingest time per query (record +
//! fsync + D), retrain time, the model's bytes and the FleetModel's CDR size. One JSON object
//! per line. Samples: the synthetic Reacher-like task of the core benchmarks, cut to the
//! Reacher's 10-d observation.

#[path = "peers/reacher_task.rs"]
mod reacher_task;

use std::time::{Duration, Instant};

use bagger::fleet::learner_node::{LearnerInit, LearnerNode, Outputs};
use bagger::fleet::learner_params::load_sources;
use bagger::msgs::{FleetAck, FleetModel, FleetProgress, FleetQuery, Header, QueriedSample};
use bagger::ros::arbiter_node::TrainJob;
use bagger::ros::args::{NodeIdentity, ParamSource};

#[derive(Default)]
struct Out {
    models: Vec<FleetModel>,
    jobs: Vec<TrainJob>,
    acks: usize,
}
impl Outputs for Out {
    fn ack(&mut self, _: FleetAck) {
        self.acks += 1;
    }
    fn model(&mut self, m: FleetModel) {
        self.models.push(m);
    }
    fn train(&mut self, job: TrainJob) {
        self.jobs.push(job);
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let sizes: Vec<usize> = std::env::var("FLEET_SIZES")
        .unwrap_or_else(|_| "1000,10000,100000".into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    let robots: usize = std::env::var("ROBOTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(8);
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let nmax = sizes.iter().copied().max().unwrap_or(1000);
    let (x, a, _) = reacher_task::generate(nmax, 5);
    let tmp = tempfile::tempdir()?;
    for &n in &sizes {
        let id = NodeIdentity {
            namespace: "/fleet".into(),
            name: "bagger_learner".into(),
            enclave: None,
        };
        let sources = vec![
            ParamSource::File(root.join("config/reacher.yaml")),
            ParamSource::Override {
                name: "robots".into(),
                value: robots.to_string(),
            },
        ];
        let (_, s) = load_sources(&sources, &id)?;
        let dir = tmp.path().join(format!("fleet_{n}"));
        let mut node = LearnerNode::new(LearnerInit {
            settings: s,
            record_dir: Some(dir.clone()),
        })?;
        let mut out = Out::default();
        let t = Instant::now();
        let mut seq = vec![0u64; robots];
        let t_ingest = Instant::now();
        let mut batch = Vec::with_capacity(100);
        for j in 0..n {
            let r = j % robots;
            seq[r] += 1;
            batch.push(FleetQuery {
                header: Header::now(""),
                robot: format!("robot_{r}"),
                seq: seq[r],
                sample: QueriedSample {
                    header: Header::now(""),
                    episode: 0,
                    step: j as u32,
                    model_version: 0,
                    observation: x.column(j).as_slice()[..10].to_vec(),
                    expert_action: a.column(j).as_slice().to_vec(),
                    novice_action: vec![0.0, 0.0],
                    mu: 0.1,
                    sigma: 0.05,
                },
            });
            if batch.len() == 100 || j + 1 == n {
                node.on_queries(std::mem::take(&mut batch), t, &mut out);
            }
        }
        let ingest = t_ingest.elapsed();
        assert_eq!(node.dataset().len(), n, "every query durable");
        for (r, last) in seq.iter().enumerate() {
            node.on_progress(
                FleetProgress {
                    header: Header::now(""),
                    robot: format!("robot_{r}"),
                    episode: 0,
                    last_seq: *last,
                    ..FleetProgress::default()
                },
                t,
                &mut out,
            );
        }
        let job = out.jobs.pop().ok_or("no retrain for the round")?;
        let result = job.run();
        let took: Duration = result.took();
        node.on_trained(result, t, &mut out);
        let m = out.models.pop().ok_or("no model")?;
        let cdr = bagger::record::encode(&m)?.len();
        let query_cdr = bagger::record::encode(&FleetQuery {
            header: Header::now(""),
            robot: "robot_0".into(),
            seq: 1,
            sample: QueriedSample {
                observation: vec![0.0; 10],
                expert_action: vec![0.0; 2],
                novice_action: vec![0.0; 2],
                ..QueriedSample::default()
            },
        })?
        .len();
        let bag_bytes: u64 = std::fs::read_dir(&dir)?
            .filter_map(|e| e.ok())
            .filter_map(|e| e.metadata().ok())
            .map(|m| m.len())
            .sum();
        println!(
            "{{\"bench\": \"fleet_learner/{n}\", \"robots\": {robots}, \"ingest_us_per_query\": {:.2}, \"retrain_s\": {:.3}, \"model_bytes\": {}, \"fleet_model_cdr_bytes\": {cdr}, \"fleet_query_cdr_bytes\": {query_cdr}, \"bag_bytes\": {bag_bytes}, \"round_done\": {}}}",
            ingest.as_secs_f64() * 1e6 / n as f64,
            took.as_secs_f64(),
            m.model.len(),
            node.round_done()
        );
        node.shutdown();
    }
    Ok(())
}
