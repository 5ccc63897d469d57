//! Replay throughput at Reacher sizes (11-d observation, 2-d action, psi 2x16, M = 32).
//!
//! Three rows, per decision, side by side:
//! - `predict_only`: the error predictor alone on each state (the floor: the gate's arithmetic);
//! - `gate_replay`: `replay::engine::replay`, the gate over every step as `bagger replay` runs it;
//! - `read_and_replay`: reading the steps from an in-memory MCAP bag, then the replay.
//!
//! Target: >= 100k decisions/s on one core for `gate_replay`.
//!
//! The `*_cpu` rows time the same work in this thread's CPU time (Linux
//! `/proc/thread-self/schedstat`), so a machine shared with other jobs still gives the
//! one-core figure; the plain rows are wall-clock time.

use std::collections::BTreeMap;
use std::io::Cursor;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};

use bagger::core::dataset::Dataset;
use bagger::core::gate::{build_gate, GateConfig};
use bagger::core::learner::{Learner, LearnerConfig};
use bagger::core::predictor::ErrorPredictor;
use bagger::core::rng::step_key;
use bagger::msgs::{Command, Header, Observation, RosMessage, Time};
use bagger::record::{encode as encode_cdr, schema_text as ros2msg_schema};
use bagger::replay::bag::{read_roles_bytes, BagOptions};
use bagger::replay::engine::{replay, NoviceSource};
use bagger::replay::steps::{assemble_steps, Step};

const N: usize = 20_000;

/// This thread's CPU time in ns (Linux), or `None` elsewhere.
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// Times `f` in thread CPU time (falls back to wall time off Linux).
fn cpu_time(iters: u64, mut f: impl FnMut()) -> std::time::Duration {
    let (c0, w0) = (thread_cpu_ns(), std::time::Instant::now());
    for _ in 0..iters {
        f();
    }
    match (c0, thread_cpu_ns()) {
        (Some(a), Some(b)) => std::time::Duration::from_nanos(b.saturating_sub(a)),
        _ => w0.elapsed(),
    }
}

fn state(k: usize) -> Vec<f64> {
    (0..11)
        .map(|i| ((k * 11 + i) as f64 * 0.377).sin())
        .collect()
}
fn expert(s: &[f64]) -> Vec<f64> {
    vec![(s[0] - s[3]).tanh(), (s[1] * s[2]).tanh()]
}
fn novice(s: &[f64]) -> Vec<f64> {
    let a = expert(s);
    vec![a[0] + 0.2 * s[5], a[1] - 0.1 * s[6]]
}

fn bag_bytes() -> Vec<u8> {
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .create(Cursor::new(Vec::new()))
        .unwrap();
    let ch = |w: &mut mcap::Writer<Cursor<Vec<u8>>>, topic: &str, name: String, text: String| {
        let sid = w.add_schema(&name, "ros2msg", text.as_bytes()).unwrap();
        w.add_channel(sid, topic, "cdr", &BTreeMap::new()).unwrap()
    };
    let o = ch(
        &mut w,
        "/observation",
        Observation::type_name(),
        ros2msg_schema::<Observation>(),
    );
    let n = ch(
        &mut w,
        "/novice/command",
        Command::type_name(),
        ros2msg_schema::<Command>(),
    );
    let e = ch(
        &mut w,
        "/expert/command",
        Command::type_name(),
        ros2msg_schema::<Command>(),
    );
    let mut seq = 0;
    for k in 0..N {
        let t = 1_000_000_000 + k as u64 * 20_000_000;
        let h = Header {
            stamp: Time::from_nanos(t),
            frame_id: String::new(),
        };
        let s = state(k);
        let (ep, st) = ((k / 500) as u32, (k % 500) as u32);
        let msgs: [(u16, Vec<u8>); 3] = [
            (
                o,
                encode_cdr(&Observation {
                    header: h.clone(),
                    episode: ep,
                    step: st,
                    data: s.clone(),
                })
                .unwrap(),
            ),
            (
                n,
                encode_cdr(&Command {
                    header: h.clone(),
                    episode: ep,
                    step: st,
                    model_version: 1,
                    data: novice(&s),
                })
                .unwrap(),
            ),
            (
                e,
                encode_cdr(&Command {
                    header: h.clone(),
                    episode: ep,
                    step: st,
                    model_version: 0,
                    data: expert(&s),
                })
                .unwrap(),
            ),
        ];
        for (c, d) in msgs {
            seq += 1;
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: c,
                    sequence: seq,
                    log_time: t,
                    publish_time: t,
                },
                &d,
            )
            .unwrap();
        }
    }
    w.finish().unwrap();
    w.into_inner().into_inner()
}

fn bench(c: &mut Criterion) {
    let bytes = bag_bytes();
    let opts = BagOptions::default();
    let bag = read_roles_bytes("bench.mcap", &bytes, &opts).unwrap();
    let steps: Vec<Step> = assemble_steps(&bag, 0, &opts);
    assert_eq!(steps.len(), N);
    let mut data = Dataset::new(11, 2);
    for s in steps.iter().take(2000) {
        data.push(&s.state, s.expert.as_deref().unwrap()).unwrap();
    }
    let (model, _) = Learner::new(LearnerConfig::default())
        .train(&data, 1, 0)
        .unwrap();
    let gate = build_gate(&GateConfig::default()).unwrap();
    let pred = model.predictor.as_ref().unwrap();

    let mut g = c.benchmark_group("replay_reacher");
    g.throughput(Throughput::Elements(N as u64));
    g.sample_size(10);
    g.bench_function("predict_only", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for s in &steps {
                acc += pred.predict(&s.state, step_key(0, s.episode, s.step)).mu;
            }
            acc
        })
    });
    g.bench_function("gate_replay", |b| {
        b.iter(|| {
            replay(
                gate.as_ref(),
                Some(&model),
                &steps,
                NoviceSource::Auto,
                true,
                &mut |_| {},
            )
            .len()
        })
    });
    g.bench_function("read_and_replay", |b| {
        b.iter(|| {
            let bag = read_roles_bytes("bench.mcap", &bytes, &opts).unwrap();
            let st = assemble_steps(&bag, 0, &opts);
            replay(
                gate.as_ref(),
                Some(&model),
                &st,
                NoviceSource::Auto,
                true,
                &mut |_| {},
            )
            .len()
        })
    });
    g.bench_function("predict_only_cpu", |b| {
        b.iter_custom(|iters| {
            cpu_time(iters, || {
                let mut acc = 0.0;
                for s in &steps {
                    acc += pred.predict(&s.state, step_key(0, s.episode, s.step)).mu;
                }
                std::hint::black_box(acc);
            })
        })
    });
    g.bench_function("gate_replay_cpu", |b| {
        b.iter_custom(|iters| {
            cpu_time(iters, || {
                std::hint::black_box(
                    replay(
                        gate.as_ref(),
                        Some(&model),
                        &steps,
                        NoviceSource::Auto,
                        true,
                        &mut |_| {},
                    )
                    .len(),
                );
            })
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
