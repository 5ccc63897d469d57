//! The fleet's learner without DDS (src/fleet/learner_node.rs): rounds, durability,
//! duplicates, resume, real time. Retrains run for real (the Reacher's MLP novice and psi).

use std::path::Path;
use std::time::{Duration, Instant};

use bagger::fleet::learner_node::{LearnerInit, LearnerNode, Outputs};
use bagger::fleet::learner_params::{load_sources, LearnerSettings};
use bagger::msgs::{FleetAck, FleetModel, FleetProgress, FleetQuery, Header, QueriedSample};
use bagger::ros::arbiter_node::TrainJob;
use bagger::ros::args::{NodeIdentity, ParamSource};

const OBS: usize = 10;

#[derive(Default)]
struct Out {
    acks: Vec<FleetAck>,
    models: Vec<FleetModel>,
    jobs: Vec<TrainJob>,
}

impl Outputs for Out {
    fn ack(&mut self, a: FleetAck) {
        self.acks.push(a);
    }
    fn model(&mut self, m: FleetModel) {
        self.models.push(m);
    }
    fn train(&mut self, job: TrainJob) {
        self.jobs.push(job);
    }
}

fn settings(overrides: &[(&str, &str)]) -> LearnerSettings {
    let sources: Vec<ParamSource> = [("obs_dim", "10"), ("min_samples", "8")]
        .iter()
        .chain(overrides)
        .map(|(n, v)| ParamSource::Override {
            name: (*n).into(),
            value: (*v).into(),
        })
        .collect();
    let id = NodeIdentity {
        namespace: "/fleet".into(),
        name: "bagger_learner".into(),
        enclave: None,
    };
    load_sources(&sources, &id).unwrap().1
}

fn learner(s: LearnerSettings, dir: Option<&Path>) -> LearnerNode {
    LearnerNode::new(LearnerInit {
        settings: s,
        record_dir: dir.map(Path::to_path_buf),
    })
    .unwrap()
}

fn state(r: u32, seq: u64) -> Vec<f64> {
    (0..OBS)
        .map(|i| ((f64::from(r) * 13.0 + seq as f64 * 7.0 + i as f64) * 0.37).sin())
        .collect()
}

fn query(robot: u32, seq: u64) -> FleetQuery {
    let s = state(robot, seq);
    FleetQuery {
        header: Header::now(""),
        robot: format!("robot_{robot}"),
        seq,
        sample: QueriedSample {
            header: Header::now(""),
            episode: 0,
            step: seq as u32,
            model_version: 0,
            expert_action: vec![
                (0.8 * s[0]).clamp(-1.0, 1.0),
                (-0.5 * s[1]).clamp(-1.0, 1.0),
            ],
            observation: s,
            novice_action: vec![],
            mu: 0.0,
            sigma: 0.0,
        },
    }
}

fn queries(robot: u32, seqs: std::ops::RangeInclusive<u64>) -> Vec<FleetQuery> {
    seqs.map(|s| query(robot, s)).collect()
}

fn progress(robot: u32, episode: u32, last_seq: u64) -> FleetProgress {
    FleetProgress {
        header: Header::now(""),
        robot: format!("robot_{robot}"),
        episode,
        last_seq,
        episode_return: -1.0,
        length: 50,
        queries: 3,
        expert_steps: 3,
        idle_steps: 0,
    }
}

/// Runs every pending retrain to completion, as the pool would.
fn run_jobs(n: &mut LearnerNode, out: &mut Out, now: Instant) -> usize {
    let mut ran = 0;
    while let Some(job) = out.jobs.pop() {
        let r = job.run();
        n.on_trained(r, now, out);
        ran += 1;
    }
    ran
}

#[test]
fn a_round_waits_for_every_robot_and_its_durable_queries() {
    let dir = tempfile::tempdir().unwrap();
    let mut n = learner(settings(&[("robots", "2")]), Some(dir.path()));
    let mut out = Out::default();
    let t = Instant::now();
    n.start(t, &mut out);
    assert_eq!(out.acks.last().unwrap().round_done, -1);

    n.on_queries(queries(0, 1..=6), t, &mut out);
    n.on_progress(progress(0, 0, 6), t, &mut out);
    // One robot of two: no round.
    assert!(out.jobs.is_empty());
    assert_eq!(n.round_done(), -1);

    n.on_queries(queries(1, 1..=3), t, &mut out);
    // robot_1 says its episode 0 ended at seq 5, but 4 and 5 are not here yet.
    n.on_progress(progress(1, 0, 5), t, &mut out);
    assert!(
        out.jobs.is_empty(),
        "a round closed without robot_1's seqs 4, 5"
    );
    let ack = out.acks.last().unwrap();
    assert_eq!(ack.robots, vec!["robot_0", "robot_1"]);
    assert_eq!(ack.acked_seq, vec![6, 3]);
    assert_eq!(ack.round_done, -1);

    // Seq 5 before 4: 5 is durable but the ack covers only the gapless prefix.
    n.on_queries(vec![query(1, 5)], t, &mut out);
    assert_eq!(out.acks.last().unwrap().acked_seq, vec![6, 3]);
    assert!(out.jobs.is_empty());
    n.on_queries(vec![query(1, 4)], t, &mut out);
    assert_eq!(out.acks.last().unwrap().acked_seq, vec![6, 5]);
    assert_eq!(out.jobs.len(), 1, "the round's retrain");
    assert_eq!(out.jobs[0].data_len(), 11);
    assert_eq!(run_jobs(&mut n, &mut out, t), 1);

    assert_eq!(out.models.len(), 1);
    let m = &out.models[0];
    assert_eq!((m.round, m.model_version, m.dataset_size), (0, 1, 11));
    assert_eq!(m.format, FleetModel::FORMAT_MODEL_V1);
    let model = bagger::core::model::Model::from_bytes(&m.model).unwrap();
    assert_eq!(
        (model.version, model.obs_dim(), model.act_dim()),
        (1, OBS, 2)
    );
    assert!(m.k.is_nan(), "fixed k_mode: the arbiter keeps its own k");
    // The model goes out before the ack that closes its round.
    let ack = out.acks.last().unwrap();
    assert_eq!(
        (ack.round_done, ack.model_version, ack.dataset_size),
        (0, 1, 11)
    );
}

#[test]
fn duplicates_are_dropped_by_robot_and_seq() {
    let mut n = learner(settings(&[("robots", "2")]), None);
    let mut out = Out::default();
    let t = Instant::now();
    n.on_queries(queries(0, 1..=4), t, &mut out);
    // A resend of 2..=4 and a fresh 5, and the same seqs from another robot.
    let mut batch = queries(0, 2..=5);
    batch.push(query(0, 5));
    n.on_queries(batch, t, &mut out);
    n.on_queries(queries(1, 1..=2), t, &mut out);
    assert_eq!(n.dataset().len(), 7);
    assert_eq!(n.dropped_duplicates(), 4);
    assert_eq!(out.acks.last().unwrap().acked_seq, vec![5, 2]);
    // A query of the wrong size or without a name is refused, not added.
    let mut bad = query(1, 3);
    bad.sample.observation.pop();
    let mut anon = query(1, 3);
    anon.robot.clear();
    n.on_queries(vec![bad, anon], t, &mut out);
    assert_eq!(n.dataset().len(), 7);
    assert_eq!(out.acks.last().unwrap().acked_seq, vec![5, 2]);
}

#[test]
fn a_restart_gives_back_d_the_acks_and_the_last_round() {
    let tmp = tempfile::tempdir().unwrap();
    // Not the temporary directory itself: its name starts with a dot, and so would the files.
    let dir = tmp.path().join("fleet");
    let s = settings(&[("robots", "2")]);
    let t = Instant::now();
    let (states, ack) = {
        let mut n = learner(s.clone(), Some(&dir));
        let mut out = Out::default();
        n.start(t, &mut out);
        n.on_queries(queries(0, 1..=5), t, &mut out);
        n.on_queries(queries(1, 1..=4), t, &mut out);
        n.on_progress(progress(0, 0, 5), t, &mut out);
        n.on_progress(progress(1, 0, 4), t, &mut out);
        run_jobs(&mut n, &mut out, t);
        // Round 1 half reported: robot_0 only.
        n.on_queries(queries(0, 6..=7), t, &mut out);
        n.on_progress(progress(0, 1, 7), t, &mut out);
        assert_eq!(n.round_done(), 0);
        let d = n.dataset();
        let states: Vec<Vec<f64>> = (0..d.len()).map(|i| d.state(i).to_vec()).collect();
        // A crash: no shutdown, the file has no footer.
        (states, out.acks.last().unwrap().clone())
    };
    let mut n = learner(s, Some(&dir));
    let d = n.dataset();
    let again: Vec<Vec<f64>> = (0..d.len()).map(|i| d.state(i).to_vec()).collect();
    assert_eq!(again, states);
    let a = n.ack();
    assert_eq!(a.robots, ack.robots);
    assert_eq!(a.acked_seq, vec![7, 4]);
    assert_eq!((a.round_done, a.model_version), (0, 1));
    // A resent query is still a duplicate; robot_1's progress closes round 1 from the bag's.
    let mut out = Out::default();
    n.on_queries(queries(1, 3..=4), t, &mut out);
    assert_eq!(n.dropped_duplicates(), 2);
    n.on_queries(queries(1, 5..=5), t, &mut out);
    n.on_progress(progress(1, 1, 5), t, &mut out);
    assert_eq!(out.jobs.len(), 1);
    run_jobs(&mut n, &mut out, t);
    let m = out.models.last().unwrap();
    assert_eq!((m.round, m.model_version, m.dataset_size), (1, 2, 12));
    assert_eq!(n.round_done(), 1);
}

#[test]
fn one_model_per_round_and_a_late_robot_closes_the_rounds_it_skipped() {
    let mut n = learner(settings(&[("robots", "2")]), None);
    let mut out = Out::default();
    let t = Instant::now();
    let mut seq = [0u64; 2];
    for e in 0..3u32 {
        for r in 0..2u32 {
            let from = seq[r as usize] + 1;
            seq[r as usize] += 5;
            n.on_queries(queries(r, from..=seq[r as usize]), t, &mut out);
            n.on_progress(progress(r, e, seq[r as usize]), t, &mut out);
        }
        assert_eq!(run_jobs(&mut n, &mut out, t), 1, "round {e}");
    }
    let rounds: Vec<(i64, u64, u64)> = out
        .models
        .iter()
        .map(|m| (m.round, m.model_version, m.dataset_size))
        .collect();
    assert_eq!(rounds, vec![(0, 1, 10), (1, 2, 20), (2, 3, 30)]);
    // robot_0 runs to episode 5; robot_1 reports episode 5 directly (it resumed there).
    n.on_queries(queries(0, 16..=18), t, &mut out);
    n.on_progress(progress(0, 5, 18), t, &mut out);
    n.on_progress(progress(1, 5, 15), t, &mut out);
    assert_eq!(
        run_jobs(&mut n, &mut out, t),
        1,
        "rounds 3..5 close with one retrain"
    );
    assert_eq!(out.models.last().unwrap().round, 5);
    assert_eq!(n.round_done(), 5);
}

#[test]
fn below_min_samples_a_round_closes_without_a_model() {
    let mut n = learner(settings(&[("robots", "1"), ("min_samples", "50")]), None);
    let mut out = Out::default();
    let t = Instant::now();
    n.on_queries(queries(0, 1..=3), t, &mut out);
    n.on_progress(progress(0, 0, 3), t, &mut out);
    assert!(out.jobs.is_empty() && out.models.is_empty());
    assert_eq!(out.acks.last().unwrap().round_done, 0);
}

#[test]
fn real_time_retrains_when_idle_and_d_grew_at_most_every_period() {
    let mut n = learner(
        settings(&[
            ("robots", "1"),
            ("mode", "realtime"),
            ("retrain_period_ms", "1000"),
        ]),
        None,
    );
    let mut out = Out::default();
    let t = Instant::now();
    n.on_queries(queries(0, 1..=10), t, &mut out);
    // A round closes at once, without a retrain of its own.
    n.on_progress(progress(0, 0, 10), t, &mut out);
    assert!(out.jobs.is_empty());
    assert_eq!(n.round_done(), 0);
    n.on_tick(t, &mut out);
    assert_eq!(out.jobs.len(), 1);
    // While it trains, no second one.
    n.on_queries(queries(0, 11..=12), t, &mut out);
    n.on_tick(t + Duration::from_secs(2), &mut out);
    assert_eq!(out.jobs.len(), 1);
    run_jobs(&mut n, &mut out, t);
    assert_eq!(out.models.last().unwrap().round, -1);
    // D grew, but the period since the last start has not passed.
    n.on_tick(t + Duration::from_millis(500), &mut out);
    assert!(out.jobs.is_empty());
    n.on_tick(t + Duration::from_millis(1000), &mut out);
    assert_eq!(out.jobs.len(), 1);
    assert_eq!(out.jobs[0].data_len(), 12);
    run_jobs(&mut n, &mut out, t);
    // Idle and nothing new: no retrain.
    n.on_tick(t + Duration::from_secs(5), &mut out);
    assert!(out.jobs.is_empty());
}

#[test]
fn the_task_params_file_configures_the_learner() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("task.yaml");
    std::fs::write(
        &f,
        "/**/bagger_arbiter:\n  ros__parameters:\n    obs_dim: 7\n    min_samples: 33\n/**/bagger_learner:\n  ros__parameters:\n    robots: 4\n",
    )
    .unwrap();
    let id = NodeIdentity {
        namespace: "/fleet".into(),
        name: "bagger_learner".into(),
        enclave: None,
    };
    let sources = vec![
        ParamSource::File(f),
        ParamSource::Override {
            name: "retrain_period_ms".into(),
            value: "250".into(),
        },
    ];
    let (_, s) = load_sources(&sources, &id).unwrap();
    assert_eq!(s.task.arbiter.obs_dim, 7);
    assert_eq!(s.task.learner.min_samples, 33);
    assert_eq!(s.robots, 4);
    assert_eq!(s.retrain_period, Duration::from_millis(250));
    let bad = vec![ParamSource::Override {
        name: "robots".into(),
        value: "0".into(),
    }];
    assert!(load_sources(&bad, &id).is_err());
}
