//! `novice: in_process` and the per-step timing of the arbiter node, driven without DDS as in
//! `tests/arbiter_node.rs`: synthetic events in, the outputs collected; training is real.

mod common;
use common::{event, settings, Captured};

fn node(overrides: &[(&str, &str)]) -> ArbiterNode {
    common::node(settings(overrides), None, None)
}

use std::time::{Duration, Instant};

use bagger::core::policy::NovicePolicy;
use bagger::msgs::{Command, Decision, EpisodeEvent, Header, Observation, Source};
use bagger::ros::arbiter_node::ArbiterNode;

const OBS: usize = 10;

fn state(k: u32) -> Vec<f64> {
    (0..OBS)
        .map(|i| ((f64::from(k % 40) * 7.0 + i as f64) * 0.37).sin())
        .collect()
}

fn obs(e: u32, k: u32) -> Observation {
    Observation {
        header: Header::now("sim"),
        episode: e,
        step: k,
        data: state(k),
    }
}

fn expert(e: u32, k: u32) -> Command {
    let s = state(k);
    Command {
        header: Header::now("sim"),
        episode: e,
        step: k,
        model_version: 0,
        data: vec![
            (0.8 * s[0]).clamp(-1.0, 1.0),
            (-0.5 * s[1]).clamp(-1.0, 1.0),
        ],
    }
}

/// Episode 0 with the expert only (no model yet), then the retrain it asks for.
fn train(n: &mut ArbiterNode, out: &mut Captured, t0: Instant) {
    n.on_episode(event(EpisodeEvent::START, 0, 0), t0, out);
    for k in 0..40 {
        n.on_observation(obs(0, k), t0, out);
        n.on_expert(expert(0, k), t0, out);
    }
    n.on_episode(event(EpisodeEvent::END, 0, 40), t0, out);
    while let Some(job) = out.jobs.pop() {
        let r = job.run();
        n.on_trained(r, out);
    }
    assert_eq!(n.arbiter().model_version(), 1);
}

/// Episode 1: observations only (no novice node, no expert): what the in-process novice does.
fn observe_only(n: &mut ArbiterNode, out: &mut Captured, t0: Instant, steps: u32) {
    n.on_episode(event(EpisodeEvent::START, 1, 0), t0, out);
    for k in 0..steps {
        n.on_observation(obs(1, k), t0, out);
    }
}

// tau far above any UCB: the gate lets a valid novice command act on every step.
const LENIENT: (&str, &str) = ("tau", "1000.0");

#[test]
fn the_in_process_novice_acts_without_a_novice_node() {
    let mut n = node(&[LENIENT, ("novice", "in_process")]);
    let mut out = Captured::default();
    let t0 = Instant::now();
    train(&mut n, &mut out, t0);
    let policy = NovicePolicy::from_bytes(&out.policies.last().unwrap().model).unwrap();
    let before = out.commands.len();
    observe_only(&mut n, &mut out, t0, 20);
    // Each observation is decided at once (nothing to wait for), by the novice, with the
    // action `bagger novice` would have sent for it.
    let cmds = &out.commands[before..];
    assert_eq!(cmds.len(), 20);
    for (k, c) in cmds.iter().enumerate() {
        assert_eq!((c.episode, c.step), (1, k as u32));
        assert_eq!(c.model_version, 1);
        assert_eq!(c.data, policy.act(&state(k as u32)), "step {k}");
    }
    let decided: Vec<&Decision> = out.decisions.iter().filter(|d| d.episode == 1).collect();
    assert_eq!(decided.len(), 20);
    assert!(decided.iter().all(|d| d.source == Source::Novice.code()));
    assert_eq!(n.arbiter().pending_step(), None);
    // No command for a step was counted stale or duplicate.
    let c = n.arbiter().counters();
    assert_eq!((c.stale_commands, c.duplicate_commands), (0, 0));
}

#[test]
fn with_the_topic_layout_the_arbiter_waits_for_the_novice_node() {
    let mut n = node(&[LENIENT]);
    let mut out = Captured::default();
    let t0 = Instant::now();
    train(&mut n, &mut out, t0);
    let before = out.commands.len();
    observe_only(&mut n, &mut out, t0, 3);
    // Each newer observation closes the step before it without a novice: the expert is
    // missing too, so the fallback acts; the last step is still open.
    assert_eq!(out.commands.len() - before, 2);
    assert!(out
        .decisions
        .iter()
        .filter(|d| d.episode == 1)
        .all(|d| d.source == Source::Fallback.code()));
    assert_eq!(n.arbiter().pending_step(), Some((1, 2)));
}

#[test]
fn a_malformed_observation_gets_no_in_process_novice_command() {
    let mut n = node(&[LENIENT, ("novice", "in_process")]);
    let mut out = Captured::default();
    let t0 = Instant::now();
    train(&mut n, &mut out, t0);
    n.on_episode(event(EpisodeEvent::START, 1, 0), t0, &mut out);
    let mut o = obs(1, 0);
    o.data[3] = f64::NAN;
    n.on_observation(o, t0, &mut out);
    // Not decided by a novice: the step waits for the expert (no gate on a broken state).
    assert_eq!(n.arbiter().pending_step(), Some((1, 0)));
    n.on_expert(expert(1, 0), t0, &mut out);
    let d = out.decisions.last().unwrap();
    assert_eq!((d.step, d.source), (0, Source::Expert.code()));
}

#[test]
fn every_command_is_timed_and_reported() {
    let mut n = node(&[LENIENT, ("novice", "in_process")]);
    let mut out = Captured::default();
    let t0 = Instant::now();
    train(&mut n, &mut out, t0);
    observe_only(&mut n, &mut out, t0, 25);
    let commands = out.commands.len() as u64;
    assert_eq!(commands, 65);
    assert_eq!(n.step_timing().count(), commands);
    assert_eq!(n.step_work().count(), commands);
    let s = n.step_timing().summary().unwrap();
    assert!(s.p50 <= s.p99 && s.p99 <= s.p999 && s.p999 <= s.max);
    n.on_tick(t0 + Duration::from_secs(1), &mut out);
    let values = &out.diagnostics.last().unwrap().status[0].values;
    let get = |k: &str| values.iter().find(|kv| kv.key == k).unwrap().value.clone();
    assert_eq!(get("step_time_count"), "65");
    for key in [
        "step_time_p50_us",
        "step_time_p99_us",
        "step_time_p999_us",
        "step_time_max_us",
    ] {
        let v: f64 = get(key).parse().unwrap();
        assert!(v >= 0.0, "{key} = {v}");
    }
}
