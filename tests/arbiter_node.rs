//! The arbiter node driven without DDS: synthetic events in, the outputs it hands to DDS
//! collected, as dora-rs tests its nodes. The recording is real (MCAP files in a temporary
//! directory), so is training (the learner runs when the node asks for it).
//!
//! Each fault of the reliability issue has a test here; `tests/python/test_arbiter_faults.py`
//! injects the same faults into the real loop through DDS.

mod common;
use common::{event, expert_action, node, obs, settings, state, Captured};

use std::path::PathBuf;
use std::time::{Duration, Instant};

use bagger::msgs::{Command, Decision, DiagnosticStatus, EpisodeEvent, Handover, Header, Source};
use bagger::record::{read_queries, resume};
use bagger::ros::arbiter_node::ArbiterNode;
use bagger::ros::diagnostics::RecordingState;

const ACT: usize = 2;

fn expert(e: u32, k: u32) -> Command {
    Command {
        header: Header::now("sim"),
        episode: e,
        step: k,
        model_version: 0,
        data: expert_action(&state(e, k)),
    }
}

/// Runs the lockstep protocol for one episode: START, then each step's observation and expert
/// command (the novice acts only with a model; here there is none until a retrain lands), END,
/// and every retrain the node asks for, run to completion.
fn episode(n: &mut ArbiterNode, out: &mut Captured, e: u32, steps: u32, t0: Instant) {
    n.on_episode(event(EpisodeEvent::START, e, 0), t0, out);
    for k in 0..steps {
        let now = t0 + Duration::from_millis(u64::from(k));
        n.on_observation(obs(e, k), now, out);
        n.on_expert(expert(e, k), now, out);
        n.on_deadline(now + Duration::from_secs(1), out);
    }
    n.on_episode(event(EpisodeEvent::END, e, steps), t0, out);
    finish_training(n, out);
}

fn finish_training(n: &mut ArbiterNode, out: &mut Captured) {
    while let Some(job) = out.jobs.pop() {
        let r = job.run();
        n.on_trained(r, out);
    }
}

/// The level of the arbitration status in a fresh diagnostics report.
fn arbitration_level(n: &mut ArbiterNode, out: &mut Captured, now: Instant) -> u8 {
    n.on_tick(now, out);
    let d = out.diagnostics.last().expect("a report");
    d.status[0].level
}

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

/// Each (episode, step) of `decisions` that got a command: exactly one command, sent before
/// its decision.
fn check_one_command_before_each_decision(out: &Captured) {
    use std::collections::BTreeMap;
    let mut seen: BTreeMap<(u32, u32), Vec<&str>> = BTreeMap::new();
    for (e, k, what) in &out.order {
        seen.entry((*e, *k)).or_default().push(what);
    }
    for d in &out.decisions {
        let kinds = &seen[&(d.episode, d.step)];
        if d.source != Source::Refused.code() {
            assert_eq!(
                kinds.iter().filter(|k| **k == "command").count(),
                1,
                "step {:?}: {kinds:?}",
                (d.episode, d.step)
            );
            assert_eq!(
                kinds[0],
                "command",
                "command first at {:?}",
                (d.episode, d.step)
            );
        }
    }
}

#[test]
fn a_glitched_observation_is_refused_and_the_episode_goes_on() {
    let mut n = node(settings(&[]), None, None);
    let mut out = Captured::default();
    let t0 = Instant::now();
    n.on_episode(event(EpisodeEvent::START, 2, 0), t0, &mut out);
    let mut observations = 0;
    for k in 0..20u32 {
        n.on_observation(obs(2, k), t0, &mut out);
        n.on_expert(expert(2, k), t0, &mut out);
        observations += 1;
        if k == 4 {
            // The user's glitch: one extra Observation{episode 2, step 4294967295}.
            n.on_observation(obs(2, u32::MAX), t0, &mut out);
            observations += 1;
        }
    }
    assert_eq!(
        out.decisions.len(),
        observations,
        "one Decision per observation"
    );
    assert_eq!(out.commands.len(), 20, "one command per step");
    let steps: Vec<u32> = out.commands.iter().map(|c| c.step).collect();
    assert_eq!(steps, (0..20).collect::<Vec<_>>());
    let refused: Vec<&Decision> = out
        .decisions
        .iter()
        .filter(|d| d.source == Source::Refused.code())
        .collect();
    assert_eq!(refused.len(), 1);
    assert_eq!(refused[0].step, u32::MAX);
    assert_eq!(refused[0].reason, "obs_rejected_out_of_window");
    check_one_command_before_each_decision(&out);
    // The diagnostics say so.
    assert_eq!(
        arbitration_level(&mut n, &mut out, t0),
        DiagnosticStatus::WARN
    );
    let d = out.diagnostics.last().unwrap();
    assert!(d.status[0]
        .values
        .iter()
        .any(|kv| kv.key == "refused_observations" && kv.value == "1"));
    assert_eq!(n.arbiter().counters().refused_observations, 1);
}

#[test]
fn queries_are_acknowledged_only_when_on_disk() {
    // A record directory that cannot be made (its parent is a file): root can write anywhere
    // chmod forbids, so this is the failure any user can reproduce. Every label is refused as a
    // query: not acknowledged, not in D, counted.
    let dir = tmp();
    let blocker = dir.path().join("not-a-dir");
    std::fs::write(&blocker, b"x").unwrap();
    let bad = blocker.join("record");
    let mut n = node(settings(&[("gate", "dagger")]), Some(&bad), None);
    let mut out = Captured::default();
    let t0 = Instant::now();
    n.announce(&mut out);
    episode(&mut n, &mut out, 0, 15, t0);
    assert!(matches!(n.recording(), RecordingState::Failed { .. }));
    assert_eq!(out.decisions.len(), 15);
    assert!(
        out.decisions.iter().all(|d| !d.query),
        "no acknowledged query"
    );
    assert_eq!(n.queries_total(), 0);
    assert_eq!(n.dataset().len(), 0, "D holds only what the bag holds");
    assert_eq!(n.labels_unrecorded(), 15);
    let s = out.statuses.last().unwrap();
    assert_eq!(s.labels_unrecorded, 15);
    assert!(!s.recording_ok);
    assert_eq!(s.last_episode_processed, 0);
    assert_eq!(
        arbitration_level(&mut n, &mut out, t0),
        DiagnosticStatus::ERROR
    );
    let d = out.diagnostics.last().unwrap();
    assert_eq!(
        d.status[1].level,
        DiagnosticStatus::ERROR,
        "{:?}",
        d.status[1]
    );
}

#[test]
fn every_acknowledged_query_is_in_the_bag_and_d() {
    let dir = tmp();
    let bag = dir.path().join("rec");
    let mut n = node(settings(&[]), Some(&bag), None);
    let mut out = Captured::default();
    let t0 = Instant::now();
    n.start(&mut out);
    n.announce(&mut out);
    for e in 0..3 {
        episode(&mut n, &mut out, e, 30, t0);
    }
    assert!(!out.policies.is_empty(), "retrained and handed out");
    let acked: Vec<(u32, u32)> = out
        .decisions
        .iter()
        .filter(|d| d.query)
        .map(|d| (d.episode, d.step))
        .collect();
    assert!(acked.len() >= 30, "{} queries", acked.len());
    assert_eq!(n.dataset().len(), acked.len());
    n.shutdown(t0, &mut out);
    let (qs, _) = read_queries(&bag).unwrap();
    let on_disk: Vec<(u32, u32)> = qs.iter().map(|q| (q.episode, q.step)).collect();
    assert_eq!(on_disk, acked);
    check_one_command_before_each_decision(&out);
}

#[test]
fn a_resumed_node_continues_after_the_last_recorded_episode() {
    let dir = tmp();
    let bag: PathBuf = dir.path().join("rec");
    let t0 = Instant::now();
    let queries_before = {
        let mut n = node(settings(&[("gate", "dagger")]), Some(&bag), None);
        let mut out = Captured::default();
        n.announce(&mut out);
        for e in 0..2 {
            episode(&mut n, &mut out, e, 12, t0);
        }
        // No shutdown: the process dies here (the file is cut off).
        let q = n.queries_total();
        std::mem::forget(n);
        q
    };
    assert_eq!(queries_before, 24);
    let mut n = node(
        settings(&[("gate", "dagger")]),
        Some(&bag),
        Some(resume(&bag).unwrap()),
    );
    let mut out = Captured::default();
    n.start(&mut out);
    n.announce(&mut out);
    let s = out.statuses.last().unwrap();
    assert_eq!(
        s.last_episode_processed, 1,
        "announces the last episode in the bag"
    );
    assert_eq!(s.queries_total, 24);
    assert_eq!(n.dataset().len(), 24);
    // The sim continues with episode 2: nothing is recorded twice.
    episode(&mut n, &mut out, 2, 12, t0);
    n.shutdown(t0, &mut out);
    let (qs, _) = read_queries(&bag).unwrap();
    let mut keys: Vec<(u32, u32)> = qs.iter().map(|q| (q.episode, q.step)).collect();
    let n_all = keys.len();
    keys.sort_unstable();
    keys.dedup();
    assert_eq!(keys.len(), n_all, "no (episode, step) twice");
    assert_eq!(n_all, 36);
}

#[test]
fn a_dead_expert_gets_the_zero_torque_fallback() {
    let mut n = node(settings(&[("fallback", "zero")]), None, None);
    let mut out = Captured::default();
    let t0 = Instant::now();
    n.on_episode(event(EpisodeEvent::START, 0, 0), t0, &mut out);
    for k in 0..5u32 {
        let now = t0 + Duration::from_secs(u64::from(k));
        n.on_observation(obs(0, k), now, &mut out);
        if k < 2 {
            n.on_expert(expert(0, k), now, &mut out);
        }
        let due = n.next_deadline().map(|d| d - now);
        n.on_deadline(now + Duration::from_millis(500), &mut out);
        if k >= 2 {
            assert_eq!(
                due,
                Some(Duration::from_millis(500)),
                "lockstep: expert_timeout_ms"
            );
        }
    }
    assert_eq!(out.commands.len(), 5);
    for c in &out.commands[2..] {
        assert_eq!(c.data, vec![0.0; ACT]);
    }
    let fb = out
        .decisions
        .iter()
        .filter(|d| d.source == Source::Fallback.code())
        .count();
    assert_eq!(fb, 3);
    // Streamed: nothing asked; in control: the expert, then the safe command (one change).
    assert!(out.requests.is_empty());
    let who: Vec<u8> = out.handovers.iter().map(|h| h.in_control).collect();
    assert_eq!(
        who,
        [Handover::IN_CONTROL_EXPERT, Handover::IN_CONTROL_SAFE]
    );
    assert_eq!(out.handovers[1].step, 2);
    assert_eq!(out.handovers[1].reason, "expert_missing");
}

#[test]
fn a_run_time_tau_change_rebuilds_the_gate() {
    let mut n = node(settings(&[]), None, None);
    n.on_parameter("tau", &ros2_client::ParameterValue::Double(0.3));
    assert_eq!(n.gate_config().tau, 0.3);
    let mut out = Captured::default();
    n.on_observation(obs(0, 0), Instant::now(), &mut out);
    n.on_expert(expert(0, 0), Instant::now(), &mut out);
    assert_eq!(out.decisions[0].tau, 0.3);
}
