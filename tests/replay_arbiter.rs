//! The arbiter's recording, replayed with the same model and seed, reproduces its Decisions
//! exactly.
//!
//! With only the queries recorded (the arbiter's default), the queried steps are the ones that
//! replay, and their decisions are reproduced too.
//!
//! The recording is made by the arbiter's own logic (`bagger::arbiter::Arbiter`, fed
//! observations and commands as the node feeds it) and the recorder (`bagger::record::BagWriter`,
//! writing queries and decisions the way `src/ros/arbiter_node.rs` does, with wall-clock log
//! times). Beside them, the bag holds the observation and command topics, as a `ros2 bag record`
//! next to the arbiter would. Some steps have no novice command, some no expert command, one a
//! NaN novice command, so novice, expert, fallback and rejected inputs all occur.

mod replay_support;

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use bagger::arbiter::validate::Bounds;
use bagger::arbiter::{Arbiter, ArbiterConfig, Fallback, Mode, Outcome};
use bagger::core::dataset::Dataset;
use bagger::core::gate::{build_gate, GateConfig};
use bagger::core::learner::{Learner, LearnerConfig};
use bagger::core::model::Model;
use bagger::msgs::{Command, Observation, Source, Time};
use bagger::record::{BagWriter, TopicQos};
use bagger::replay::bag::BagOptions;
use bagger::replay::engine::{replay, summarize, NoviceSource};
use bagger::replay::load::load_bags;
use replay_support::*;

const QOS: TopicQos = TopicQos {
    reliable: true,
    transient_local: false,
    depth: 100,
};
const SEED: u64 = 31;
const TAU: f64 = 0.2;

fn model() -> Model {
    let mut data = Dataset::new(11, 2);
    for e in 0..2 {
        for k in 0..60 {
            let s = state(e, k);
            data.push(&s, &expert_action(&s)).unwrap();
        }
    }
    let (mut m, _) = Learner::new(LearnerConfig::default())
        .train(&data, 7, 3)
        .unwrap();
    m.version = 7;
    m
}

fn wall_ns() -> u64 {
    Time::now().as_nanos()
}

/// Runs the arbiter over 3 episodes x 80 steps and records as the node does. Returns the
/// outcomes. `with_inputs`: also record the observation and command topics.
fn record(dir: &Path, model: &Model, with_inputs: bool) -> Vec<Outcome> {
    let cfg = ArbiterConfig {
        obs_dim: 11,
        bounds: Bounds {
            low: vec![-10.0; 2],
            high: vec![10.0; 2],
        },
        novice_timeout: Duration::from_millis(5),
        expert_timeout: Duration::from_millis(15),
        fallback: Fallback::Zero,
        mode: Mode::Lockstep,
        seed: SEED,
        early_buffer: 8,
        step_deadline: None,
        step_window: 1000,
    };
    let gate = build_gate(&GateConfig {
        tau: TAU,
        seed: SEED,
        ..GateConfig::default()
    })
    .unwrap();
    let mut arb = Arbiter::new(cfg, gate);
    arb.set_model(Some(Arc::new(model.clone())));
    let mut w = BagWriter::create(dir, Vec::new()).unwrap();
    let mut outs: Vec<Outcome> = Vec::new();
    let t0 = Instant::now();
    let keep = |w: &mut BagWriter, o: Vec<Outcome>, outs: &mut Vec<Outcome>| {
        for o in o {
            if let Some(q) = &o.query {
                w.write("/queries", &QOS, q, wall_ns(), q.header.stamp.as_nanos())
                    .unwrap();
                w.sync().unwrap();
            }
            w.write(
                "/decision",
                &QOS,
                &o.decision,
                wall_ns(),
                o.decision.header.stamp.as_nanos(),
            )
            .unwrap();
            outs.push(o);
        }
    };
    for e in 0..3u32 {
        let o = arb.start_episode(e);
        keep(&mut w, o, &mut outs);
        for k in 0..80u32 {
            let now = t0 + Duration::from_millis(20 * (e * 80 + k) as u64);
            let t = T0_NS + (e * 80 + k) as u64 * DT_NS;
            let s = state(e, k);
            let obs = Observation {
                header: header(t),
                episode: e,
                step: k,
                data: s.clone(),
            };
            if with_inputs {
                w.write("/observation", &QOS, &obs, t, t).unwrap();
            }
            let o = arb.on_observation(obs, now);
            keep(&mut w, o, &mut outs);
            if k % 11 != 4 {
                let mut a = novice_action(&s);
                if k == 33 {
                    a[1] = f64::NAN;
                }
                let cmd = Command {
                    header: header(t),
                    episode: e,
                    step: k,
                    model_version: 7,
                    data: a,
                };
                if with_inputs {
                    w.write("/novice/command", &QOS, &cmd, t + 1_000_000, t)
                        .unwrap();
                }
                let o = arb.on_novice(cmd, now + Duration::from_millis(1));
                keep(&mut w, o.into_iter().collect(), &mut outs);
            }
            if k % 9 != 7 {
                let cmd = Command {
                    header: header(t),
                    episode: e,
                    step: k,
                    model_version: 0,
                    data: expert_action(&s),
                };
                if with_inputs {
                    w.write("/expert/command", &QOS, &cmd, t + 2_000_000, t)
                        .unwrap();
                }
                let o = arb.on_expert(cmd, now + Duration::from_millis(2));
                keep(&mut w, o.into_iter().collect(), &mut outs);
            }
            let o = arb.poll(now + Duration::from_millis(16));
            keep(&mut w, o.into_iter().collect(), &mut outs);
        }
        let (o, _) = arb.end_episode(e, t0 + Duration::from_millis(20 * (e * 80 + 80) as u64));
        keep(&mut w, o, &mut outs);
    }
    w.close().unwrap();
    outs
}

/// Replays `loaded` with the BAgger gate at `TAU` and `seed` and `model`, and compares it with
/// the recorded Decisions.
fn replay_seeded(
    loaded: &bagger::replay::load::Loaded,
    model: &Model,
    seed: u64,
) -> (
    Vec<bagger::replay::engine::Replayed>,
    bagger::replay::engine::Summary,
) {
    let gate = build_gate(&GateConfig {
        tau: TAU,
        seed,
        ..GateConfig::default()
    })
    .unwrap();
    let r = replay(
        gate.as_ref(),
        Some(model),
        &loaded.steps,
        NoviceSource::Auto,
        true,
        &mut |_| {},
    );
    let s = summarize(
        gate.as_ref(),
        TAU,
        seed,
        &loaded.steps,
        &r,
        &loaded.recorded,
    );
    (r, s)
}

/// Replays the arbiter's recording of 240 steps (with `record_inputs` and `record_decisions`)
/// with the gate it ran and `model`; checks that every step is in it and that every recorded
/// Decision is reproduced bit for bit.
fn replay_recording(
    bag: &Path,
    model: &Model,
) -> (
    bagger::replay::load::Loaded,
    Vec<bagger::replay::engine::Replayed>,
    bagger::replay::engine::Summary,
) {
    let loaded = load_bags(&[bag.to_path_buf()], &BagOptions::default(), &mut |_| {}).unwrap();
    assert_eq!(
        loaded.steps.len(),
        240,
        "every step, not only the queried ones"
    );
    assert_eq!(loaded.recorded.len(), 240);
    let (r, s) = replay_seeded(&loaded, model, SEED);
    assert_eq!(s.recorded_compared, 240);
    assert_eq!(s.recorded_identical, 240, "{:?}", s.first_difference);
    (loaded, r, s)
}

#[test]
fn full_recording_reproduces_every_decision() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("arbiter_run");
    let model = model();
    let outs = record(&bag, &model, true);
    assert_eq!(outs.len(), 240);
    let count = |s: Source| outs.iter().filter(|o| o.source() == Some(s)).count();
    assert!(
        count(Source::Novice) > 10 && count(Source::Expert) > 10 && count(Source::Fallback) > 0
    );
    assert!(
        outs.iter().any(|o| o.decision.reason == "novice_nonfinite"),
        "a rejected novice"
    );

    let (loaded, _, s) = replay_recording(&bag, &model);
    assert_eq!(s.queries, outs.iter().filter(|o| o.query.is_some()).count());
    assert_eq!(s.fallback, count(Source::Fallback));

    // Another seed gives other dropout masks, and the check notices.
    let (_, s2) = replay_seeded(&loaded, &model, SEED + 1);
    assert!(s2.recorded_identical < 240 && s2.first_difference.is_some());
}

#[test]
fn queries_only_recording_reproduces_the_queried_decisions() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("arbiter_queries");
    let model = model();
    let outs = record(&bag, &model, false);
    let queries = outs.iter().filter(|o| o.query.is_some()).count();
    assert!(queries > 20, "{queries}");
    let loaded = load_bags(&[bag], &BagOptions::default(), &mut |_| {}).unwrap();
    assert_eq!(loaded.steps.len(), queries, "the queries are the steps");
    let (r, s) = replay_seeded(&loaded, &model, SEED);
    assert_eq!(s.recorded_compared, queries);
    // A QueriedSample keeps only a valid novice command, so where the arbiter rejected one
    // (reason novice_nonfinite) the replay sees none (novice_missing); all else is identical.
    let rejected = outs
        .iter()
        .filter(|o| o.query.is_some() && o.decision.reason == "novice_nonfinite")
        .count();
    assert_eq!(rejected, 3);
    assert_eq!(
        s.recorded_identical,
        queries - rejected,
        "{:?}",
        s.first_difference
    );
    assert!(s
        .first_difference
        .unwrap()
        .contains("recorded EXPERT novice_nonfinite"));
    let by_key: std::collections::HashMap<(u32, u32), _> = loaded
        .recorded
        .iter()
        .map(|d| ((d.episode, d.step), d))
        .collect();
    for (st, x) in loaded.steps.iter().zip(&r) {
        let d = by_key[&(st.episode, st.step)];
        assert_eq!(d.source, x.source.code());
        assert_eq!(d.query, x.query);
        assert_eq!(d.mu.to_bits(), x.decision.mu.to_bits());
        assert_eq!(d.sigma.to_bits(), x.decision.sigma.to_bits());
        assert_eq!(d.ucb.to_bits(), x.decision.ucb.to_bits());
    }
}

/// The node's own recorder (`bagger::ros::recorder::Recorder`) with `record_inputs` and
/// `record_decisions`, fed exactly as `src/ros/arbiter_node.rs` feeds it: every received message
/// recorded before the arbiter handles it; per outcome the query (synced), then the decision.
/// `bagger replay`'s engine over that bag reproduces every Decision, step by step, and each one
/// equals the decision the arbiter made in process.
#[test]
fn node_recorder_with_record_inputs_reproduces_every_decision() {
    use bagger::ros::recorder::{Recorder, RecorderTopics};
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("arbiter_inputs");
    let model = model();
    let gate = build_gate(&GateConfig {
        tau: TAU,
        seed: SEED,
        ..GateConfig::default()
    })
    .unwrap();
    let cfg = ArbiterConfig {
        obs_dim: 11,
        bounds: Bounds {
            low: vec![-10.0; 2],
            high: vec![10.0; 2],
        },
        novice_timeout: Duration::from_millis(5),
        expert_timeout: Duration::from_millis(15),
        fallback: Fallback::Zero,
        mode: Mode::Lockstep,
        seed: SEED,
        early_buffer: 8,
        step_deadline: None,
        step_window: 1000,
    };
    let mut arb = Arbiter::new(cfg, gate);
    arb.set_model(Some(Arc::new(model.clone())));
    let mut rec = Recorder::new(RecorderTopics::in_namespace("/"), true, true);
    rec.open(&bag, Vec::new());
    let mut outs: Vec<Outcome> = Vec::new();
    let emit = |rec: &mut Recorder, o: Vec<Outcome>, outs: &mut Vec<Outcome>| {
        for o in o {
            if let Some(q) = &o.query {
                assert!(rec.query(q), "query on disk");
            }
            rec.decision(&o.decision);
            outs.push(o);
        }
    };
    let t0 = Instant::now();
    for e in 0..3u32 {
        let o = arb.start_episode(e);
        emit(&mut rec, o, &mut outs);
        for k in 0..80u32 {
            let now = t0 + Duration::from_millis(20 * (e * 80 + k) as u64);
            let t = T0_NS + (e * 80 + k) as u64 * DT_NS;
            let s = state(e, k);
            let obs = Observation {
                header: header(t),
                episode: e,
                step: k,
                data: s.clone(),
            };
            rec.observation(&obs);
            let o = arb.on_observation(obs, now);
            emit(&mut rec, o, &mut outs);
            // The expert first on odd steps, the novice first on even ones.
            let novice = (k % 11 != 4).then(|| {
                let mut a = novice_action(&s);
                if k == 33 {
                    a[1] = f64::NAN;
                }
                Command {
                    header: header(t),
                    episode: e,
                    step: k,
                    model_version: 7,
                    data: a,
                }
            });
            let expert = (k % 9 != 7).then(|| Command {
                header: header(t),
                episode: e,
                step: k,
                model_version: 0,
                data: expert_action(&s),
            });
            let mut feed = |is_novice: bool, c: Command, at: Instant, outs: &mut Vec<Outcome>| {
                let o = if is_novice {
                    rec.novice(&c);
                    arb.on_novice(c, at)
                } else {
                    rec.expert(&c);
                    arb.on_expert(c, at)
                };
                emit(&mut rec, o.into_iter().collect(), outs);
            };
            let (first, second) = if k % 2 == 0 {
                ((true, novice), (false, expert))
            } else {
                ((false, expert), (true, novice))
            };
            if let Some(c) = first.1 {
                feed(first.0, c, now + Duration::from_millis(1), &mut outs);
            }
            if let Some(c) = second.1 {
                feed(second.0, c, now + Duration::from_millis(2), &mut outs);
            }
            let o = arb.poll(now + Duration::from_millis(16));
            emit(&mut rec, o.into_iter().collect(), &mut outs);
        }
        let (o, _) = arb.end_episode(e, t0 + Duration::from_millis(20 * (e * 80 + 80) as u64));
        emit(&mut rec, o, &mut outs);
        rec.checkpoint();
    }
    rec.close();
    assert_eq!(outs.len(), 240);
    let count = |s: Source| outs.iter().filter(|o| o.source() == Some(s)).count();
    assert!(
        count(Source::Novice) > 10 && count(Source::Expert) > 10 && count(Source::Fallback) > 0
    );

    let (loaded, r, _) = replay_recording(&bag, &model);
    // Step by step against what the arbiter decided in process.
    let by_key: std::collections::HashMap<(u32, u32), &Outcome> = outs
        .iter()
        .map(|o| ((o.decision.episode, o.decision.step), o))
        .collect();
    for (st, x) in loaded.steps.iter().zip(&r) {
        let d = &by_key[&(st.episode, st.step)].decision;
        assert_eq!(d.source, x.source.code(), "{:?}", (st.episode, st.step));
        assert_eq!(d.reason, x.reason, "{:?}", (st.episode, st.step));
        assert_eq!(d.query, x.query);
        assert_eq!(d.mu.to_bits(), x.decision.mu.to_bits());
        assert_eq!(d.sigma.to_bits(), x.decision.sigma.to_bits());
        assert_eq!(d.ucb.to_bits(), x.decision.ucb.to_bits());
    }
}
