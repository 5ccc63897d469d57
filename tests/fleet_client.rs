//! The arbiter's fleet client (learner: fleet) without DDS: arbiters and a learner wired by
//! hand through their Outputs, as DDS would carry them. Recording and training are real.

mod common;
use common::{event, expert_action, node, obs, settings, state, Captured};

use std::path::Path;
use std::time::{Duration, Instant};

use bagger::fleet::learner_node::{LearnerInit, LearnerNode, Outputs as LearnerOutputs};
use bagger::fleet::learner_params::load_sources;
use bagger::msgs::{Command, EpisodeEvent, FleetAck, FleetModel, Header};
use bagger::record::resume;
use bagger::ros::arbiter_node::{ArbiterNode, TrainJob};
use bagger::ros::args::NodeIdentity;

#[derive(Default)]
struct LOut {
    acks: Vec<FleetAck>,
    models: Vec<FleetModel>,
    jobs: Vec<TrainJob>,
}
impl LearnerOutputs for LOut {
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

fn learner(robots: usize, dir: &Path) -> LearnerNode {
    let robots = robots.to_string();
    let sources = common::overrides(&[
        ("obs_dim", "10"),
        ("min_samples", "10"),
        ("robots", &robots),
    ]);
    let id = NodeIdentity {
        namespace: "/fleet".into(),
        name: "bagger_learner".into(),
        enclave: None,
    };
    let (_, s) = load_sources(&sources, &id).unwrap();
    LearnerNode::new(LearnerInit {
        settings: s,
        record_dir: Some(dir.to_path_buf()),
    })
    .unwrap()
}

fn robot(name: &str, timeout_ms: &str, dir: &Path) -> ArbiterNode {
    let s = settings(&[
        ("learner", "fleet"),
        ("robot_name", name),
        ("learner_timeout_ms", timeout_ms),
        ("min_samples", "10"),
    ]);
    node(s, Some(dir), None)
}

fn expert(e: u32, k: u32) -> Command {
    Command {
        header: Header::now("sim"),
        episode: e,
        step: k,
        model_version: 0,
        data: expert_action(&state(e, k)),
    }
}

/// One episode of `steps` steps with the expert answering each, up to and with its END.
fn episode(n: &mut ArbiterNode, out: &mut Captured, e: u32, steps: u32, t0: Instant) {
    n.on_episode(event(EpisodeEvent::START, e, 0), t0, out);
    for k in 0..steps {
        n.on_observation(obs(e, k), t0, out);
        n.on_expert(expert(e, k), t0, out);
        n.on_deadline(t0 + Duration::from_secs(1), out);
    }
    n.on_episode(event(EpisodeEvent::END, e, steps), t0, out);
}

/// Carries what the arbiters sent to the learner and back, running its retrains, until
/// nothing moves.
fn carry(
    arbiters: &mut [(&mut ArbiterNode, &mut Captured)],
    l: &mut LearnerNode,
    lout: &mut LOut,
    now: Instant,
) {
    loop {
        let mut moved = false;
        for (_, out) in arbiters.iter_mut() {
            let qs = std::mem::take(&mut out.fleet_queries);
            if !qs.is_empty() {
                l.on_queries(qs, now, lout);
                moved = true;
            }
            for p in std::mem::take(&mut out.fleet_progress) {
                l.on_progress(p, now, lout);
                moved = true;
            }
        }
        while let Some(job) = lout.jobs.pop() {
            l.on_trained(job.run(), now, lout);
            moved = true;
        }
        let models = std::mem::take(&mut lout.models);
        let acks = std::mem::take(&mut lout.acks);
        for (a, out) in arbiters.iter_mut() {
            // As DDS delivers them: the model's sample, then the ack's.
            for m in &models {
                a.on_fleet_model(m.clone(), &mut **out);
            }
            for k in &acks {
                a.on_fleet_ack(k.clone(), &mut **out);
            }
        }
        moved |= !models.is_empty() || !acks.is_empty();
        if !moved {
            return;
        }
    }
}

fn processed(out: &Captured) -> i64 {
    out.statuses.last().map_or(-1, |s| s.last_episode_processed)
}

#[test]
fn two_arbiters_and_a_learner_reach_the_same_model_after_a_round() {
    let tmp = tempfile::tempdir().unwrap();
    let t = Instant::now();
    let mut l = learner(2, &tmp.path().join("fleet"));
    let mut lout = LOut::default();
    l.start(t, &mut lout);
    let mut a0 = robot("robot_0", "60000", &tmp.path().join("r0"));
    let mut a1 = robot("robot_1", "60000", &tmp.path().join("r1"));
    let (mut o0, mut o1) = (Captured::default(), Captured::default());
    a0.announce(&mut o0);
    a1.announce(&mut o1);

    for e in 0..2u32 {
        episode(&mut a0, &mut o0, e, 12, t);
        carry(
            &mut [(&mut a0, &mut o0), (&mut a1, &mut o1)],
            &mut l,
            &mut lout,
            t,
        );
        // robot_1 has not finished episode e: robot_0's END waits for the round.
        assert_eq!(processed(&o0), i64::from(e) - 1, "episode {e}");
        assert_eq!(a0.fleet().unwrap().waiting(), Some(e));
        episode(&mut a1, &mut o1, e, 12, t);
        carry(
            &mut [(&mut a0, &mut o0), (&mut a1, &mut o1)],
            &mut l,
            &mut lout,
            t,
        );
        assert_eq!(l.round_done(), i64::from(e));
        for (a, o) in [(&a0, &o0), (&a1, &o1)] {
            assert_eq!(processed(o), i64::from(e));
            let s = o.statuses.last().unwrap();
            assert_eq!(s.model_version, l.model_version());
            assert_eq!(a.arbiter().model_version(), u64::from(e) + 1);
            // The novice that in_process runs and novice/policy carries is the fleet's.
            assert_eq!(o.policies.last().unwrap().model_version, l.model_version());
            assert!(o.jobs.is_empty(), "learner fleet: no local retrain");
            assert_eq!(a.fleet().unwrap().unacked(), 0);
        }
    }
    // The fleet's D is both robots' queries.
    assert_eq!(l.dataset().len(), a0.dataset().len() + a1.dataset().len());
    assert_eq!(l.dataset().len(), 48);
}

#[test]
fn an_arbiter_whose_learner_is_away_goes_on_with_its_last_model() {
    let tmp = tempfile::tempdir().unwrap();
    let t = Instant::now();
    let mut l = learner(1, &tmp.path().join("fleet"));
    let mut lout = LOut::default();
    let mut a = robot("robot_0", "5000", &tmp.path().join("r0"));
    let mut o = Captured::default();
    episode(&mut a, &mut o, 0, 12, t);
    carry(&mut [(&mut a, &mut o)], &mut l, &mut lout, t);
    assert_eq!(processed(&o), 0);
    assert_eq!(a.arbiter().model_version(), 1);

    // The learner is gone: nothing carried any more.
    episode(&mut a, &mut o, 1, 12, t);
    assert_eq!(o.fleet_progress.last().unwrap().episode, 1);
    a.on_tick(t + Duration::from_millis(4999), &mut o);
    assert_eq!(processed(&o), 0, "still waiting");
    a.on_tick(t + Duration::from_millis(5000), &mut o);
    assert_eq!(processed(&o), 1, "gone on after learner_timeout_ms");
    assert_eq!(o.statuses.last().unwrap().model_version, 1);
    assert_eq!(a.fleet().unwrap().timeouts(), 1);
    // It gates with model 1: the novice acts where psi trusts it (the decisions say v1).
    episode(&mut a, &mut o, 2, 5, t + Duration::from_secs(6));
    assert!(o
        .decisions
        .iter()
        .rev()
        .take(5)
        .all(|d| d.model_version == 1));
}

#[test]
fn an_unacked_query_is_resent_and_an_acked_one_is_not() {
    let tmp = tempfile::tempdir().unwrap();
    let t = Instant::now();
    let mut a = robot("robot_0", "60000", &tmp.path().join("r0"));
    let mut o = Captured::default();
    a.on_episode(event(EpisodeEvent::START, 0, 0), t, &mut o);
    for k in 0..5 {
        a.on_observation(obs(0, k), t, &mut o);
        a.on_expert(expert(0, k), t, &mut o);
    }
    let seqs: Vec<u64> = o.fleet_queries.iter().map(|q| q.seq).collect();
    assert_eq!(seqs, vec![1, 2, 3, 4, 5]);
    assert!(o.fleet_queries.iter().all(|q| q.robot == "robot_0"));
    o.fleet_queries.clear();
    let ack = |n: u64| FleetAck {
        header: Header::now(""),
        robots: vec!["robot_9".into(), "robot_0".into()],
        acked_seq: vec![40, n],
        round_done: -1,
        model_version: 0,
        dataset_size: 0,
    };
    a.on_fleet_ack(ack(3), &mut o);
    a.on_tick(t + Duration::from_secs(1), &mut o);
    let again: Vec<u64> = o.fleet_queries.iter().map(|q| q.seq).collect();
    assert_eq!(again, vec![4, 5], "only the unacked ones");
    o.fleet_queries.clear();
    // Not more than once a second.
    a.on_tick(t + Duration::from_millis(1500), &mut o);
    assert!(o.fleet_queries.is_empty());
    a.on_fleet_ack(ack(5), &mut o);
    a.on_tick(t + Duration::from_secs(3), &mut o);
    assert!(o.fleet_queries.is_empty(), "all acked: nothing resent");
    assert_eq!(a.fleet().unwrap().unacked(), 0);
}

#[test]
fn a_resumed_arbiter_numbers_on_from_its_bag_and_resends_what_the_learner_lacks() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("r0");
    let t = Instant::now();
    {
        let mut a = robot("robot_0", "60000", &dir);
        let mut o = Captured::default();
        episode(&mut a, &mut o, 0, 6, t);
        assert_eq!(o.fleet_queries.len(), 6);
    }
    let s = settings(&[("learner", "fleet"), ("robot_name", "robot_0")]);
    let mut a = node(s, Some(&dir), Some(resume(&dir).unwrap()));
    let mut o = Captured::default();
    assert_eq!(a.fleet().unwrap().last_seq(), 6);
    // The learner holds 1..=4 only.
    a.on_fleet_ack(
        FleetAck {
            header: Header::now(""),
            robots: vec!["robot_0".into()],
            acked_seq: vec![4],
            round_done: 0,
            model_version: 0,
            dataset_size: 4,
        },
        &mut o,
    );
    a.on_tick(t, &mut o);
    let again: Vec<u64> = o.fleet_queries.iter().map(|q| q.seq).collect();
    assert_eq!(again, vec![5, 6]);
    o.fleet_queries.clear();
    a.on_episode(event(EpisodeEvent::START, 1, 0), t, &mut o);
    a.on_observation(obs(1, 0), t, &mut o);
    a.on_expert(expert(1, 0), t, &mut o);
    assert_eq!(o.fleet_queries.last().unwrap().seq, 7);
}

#[test]
fn a_malformed_fleet_model_is_refused_and_the_old_one_stays() {
    let tmp = tempfile::tempdir().unwrap();
    let mut a = robot("robot_0", "60000", &tmp.path().join("r0"));
    let mut o = Captured::default();
    a.on_fleet_model(
        FleetModel {
            header: Header::now(""),
            model_version: 3,
            round: 0,
            dataset_size: 10,
            k: f64::NAN,
            format: FleetModel::FORMAT_MODEL_V1.into(),
            model: vec![1, 2, 3],
        },
        &mut o,
    );
    assert_eq!(a.arbiter().model_version(), 0);
    assert!(o.policies.is_empty());
}

#[test]
fn an_ack_that_overtakes_its_model_waits_for_the_model() {
    let tmp = tempfile::tempdir().unwrap();
    let t = Instant::now();
    let mut l = learner(1, &tmp.path().join("fleet"));
    let mut lout = LOut::default();
    let mut a = robot("robot_0", "60000", &tmp.path().join("r0"));
    let mut o = Captured::default();
    episode(&mut a, &mut o, 0, 12, t);
    l.on_queries(std::mem::take(&mut o.fleet_queries), t, &mut lout);
    for p in std::mem::take(&mut o.fleet_progress) {
        l.on_progress(p, t, &mut lout);
    }
    let job = lout.jobs.pop().unwrap();
    l.on_trained(job.run(), t, &mut lout);
    // DDS delivers the round's ack before its model (two topics).
    a.on_fleet_ack(lout.acks.last().unwrap().clone(), &mut o);
    assert_eq!(
        processed(&o),
        -1,
        "round 0 is done, but its model is not here"
    );
    a.on_fleet_model(lout.models.pop().unwrap(), &mut o);
    assert_eq!(processed(&o), 0);
    assert_eq!(o.statuses.last().unwrap().model_version, 1);
    assert_eq!(a.arbiter().model_version(), 1);
}

#[test]
fn the_progress_of_an_episode_counts_its_deferred_steps_as_idle() {
    let dir = tempfile::tempdir().unwrap();
    let s = settings(&[
        ("learner", "fleet"),
        ("robot_name", "robot_0"),
        ("expert_mode", "on_demand"),
        ("min_samples", "10"),
    ]);
    let mut n = node(s, Some(dir.path()), None);
    let mut out = Captured::default();
    let t0 = Instant::now();
    n.on_episode(event(EpisodeEvent::START, 0, 0), t0, &mut out);
    // Steps 0 and 2 answered by the expert, 1, 3 and 4 deferred by the allocator.
    for k in 0..5 {
        n.on_observation(obs(0, k), t0, &mut out);
        if k % 2 == 0 && k < 4 {
            n.on_expert(expert(0, k), t0, &mut out);
        } else {
            n.on_expert_deferred(
                bagger::msgs::ExpertDeferral {
                    header: Header::now(""),
                    episode: 0,
                    step: k,
                    reason: bagger::msgs::ExpertDeferral::REASON_NO_EXPERT_FREE.into(),
                },
                t0,
                &mut out,
            );
        }
    }
    n.on_episode(event(EpisodeEvent::END, 0, 5), t0, &mut out);
    let p = out
        .fleet_progress
        .last()
        .expect("a FleetProgress at the END");
    assert_eq!((p.episode, p.length), (0, 5));
    assert_eq!((p.queries, p.expert_steps, p.idle_steps), (2, 2, 3));
}
