//! A deferred expert request (issue 15: the fleet's allocator had no expert free) on the
//! DDS-free node: the step waiting on the expert completes at once with the safe command (or
//! the valid novice command with `deferred_action: novice`), reason `expert_deferred`, no query,
//! counted as idle; a late expert answer after it and a deferral for any other step change
//! nothing.

mod common;
use common::{event, expert_action, obs, settings, topics, Captured};

use std::time::{Duration, Instant};

use bagger::arbiter::REASON_EXPERT_DEFERRED;
use bagger::msgs::{Command, EpisodeEvent, ExpertDeferral, Handover, Header, Source};
use bagger::ros::arbiter_node::{ArbiterNode, NodeInit};
use bagger::ros::arbiter_params::Settings;

const SAFE: [f64; 2] = [0.25, -0.25];

fn on_demand(extra: &[(&str, &str)]) -> Settings {
    let mut o = vec![
        ("expert_mode", "on_demand"),
        ("fallback", "safe_command"),
        ("safe_command", "[0.25, -0.25]"),
    ];
    o.extend_from_slice(extra);
    settings(&o)
}

/// A node of robot_2's namespace (its robot name comes from there).
fn node(s: Settings) -> ArbiterNode {
    ArbiterNode::new(NodeInit {
        settings: s,
        fqn: "/robot_2/bagger_arbiter".into(),
        topics: topics(),
        record_dir: None,
        resume: None,
        model: None,
    })
    .unwrap()
}

fn deferral(e: u32, k: u32) -> ExpertDeferral {
    ExpertDeferral {
        header: Header::now(""),
        episode: e,
        step: k,
        reason: ExpertDeferral::REASON_NO_EXPERT_FREE.into(),
    }
}

fn command(e: u32, k: u32, data: Vec<f64>) -> Command {
    Command {
        header: Header::now("sim"),
        episode: e,
        step: k,
        model_version: 0,
        data,
    }
}

fn diag(out: &Captured, key: &str) -> String {
    let d = out.diagnostics.last().expect("diagnostics");
    d.status
        .iter()
        .flat_map(|s| &s.values)
        .find(|kv| kv.key == key)
        .unwrap_or_else(|| panic!("no {key} in the diagnostics"))
        .value
        .clone()
}

#[test]
fn a_deferred_step_gets_the_safe_command_no_query_and_counts_idle() {
    let mut n = node(on_demand(&[]));
    let mut out = Captured::default();
    let t0 = Instant::now();
    n.on_episode(event(EpisodeEvent::START, 0, 0), t0, &mut out);
    // Step 0: no model, the expert is needed; asked, it answers: a query.
    n.on_observation(obs(0, 0), t0, &mut out);
    assert_eq!(out.requests.len(), 1);
    let r = &out.requests[0];
    assert_eq!((r.episode, r.step, r.reason.as_str()), (0, 0, "query"));
    assert_eq!(r.robot, "robot_2");
    assert_eq!(r.tau, 0.15);
    assert!(r.ucb.is_nan() && r.sigma.is_nan() && r.risk.is_nan());
    assert!(!r.constraint);
    n.on_expert(command(0, 0, expert_action(&r.data)), t0, &mut out);
    assert_eq!(out.decisions.len(), 1);
    assert!(out.decisions[0].query);
    assert_eq!(n.queries_total(), 1);

    // Step 1: asked, then deferred: done at once with the safe command.
    let t1 = t0 + Duration::from_millis(10);
    n.on_observation(obs(0, 1), t1, &mut out);
    assert_eq!(out.requests.len(), 2);
    assert!(out.commands.len() == 1 && out.decisions.len() == 1, "waits");
    n.on_expert_deferred(deferral(0, 1), t1, &mut out);
    assert_eq!(out.commands.len(), 2);
    assert_eq!(out.commands[1].data, SAFE.to_vec());
    assert_eq!((out.commands[1].episode, out.commands[1].step), (0, 1));
    let d = &out.decisions[1];
    assert_eq!(d.source, Source::Fallback.code());
    assert_eq!(d.reason, REASON_EXPERT_DEFERRED);
    assert!(!d.query);
    // Command before its Decision; the handover says the safe command is in control, and why.
    assert_eq!(
        &out.order[2..],
        &[(0, 1, "command"), (0, 1, "decision")][..]
    );
    let h = out.handovers.last().unwrap();
    assert_eq!(h.in_control, Handover::IN_CONTROL_SAFE);
    assert_eq!(h.reason, REASON_EXPERT_DEFERRED);
    // No query: neither acknowledged nor in D.
    assert_eq!(n.queries_total(), 1);
    assert_eq!(n.dataset().len(), 1);
    let c = n.arbiter().counters();
    assert_eq!((c.idle_steps, c.queries, c.fallback), (1, 1, 1));
    n.on_tick(t1, &mut out);
    assert_eq!(diag(&out, "idle_steps"), "1");
}

#[test]
fn deferred_and_answered_steps_alternate() {
    let mut n = node(on_demand(&[]));
    let mut out = Captured::default();
    let t0 = Instant::now();
    n.on_episode(event(EpisodeEvent::START, 0, 0), t0, &mut out);
    for k in 0..4 {
        n.on_observation(obs(0, k), t0, &mut out);
        if k % 2 == 0 {
            n.on_expert_deferred(deferral(0, k), t0, &mut out);
        } else {
            let r = out.requests.last().unwrap().clone();
            n.on_expert(command(0, k, expert_action(&r.data)), t0, &mut out);
        }
    }
    assert_eq!(out.decisions.len(), 4);
    let reasons: Vec<&str> = out.decisions.iter().map(|d| d.reason.as_str()).collect();
    assert_eq!(
        reasons,
        [
            REASON_EXPERT_DEFERRED,
            "no_model",
            REASON_EXPERT_DEFERRED,
            "no_model"
        ]
    );
    assert_eq!(n.arbiter().counters().idle_steps, 2);
    assert_eq!(n.queries_total(), 2);
}

#[test]
fn deferred_action_novice_sends_the_valid_novice_command() {
    let mut n = node(on_demand(&[("deferred_action", "novice")]));
    let mut out = Captured::default();
    let t0 = Instant::now();
    n.on_episode(event(EpisodeEvent::START, 0, 0), t0, &mut out);
    // The novice's command comes first (as an in-process novice's would); no model, so the
    // gate sends the expert, who is asked and deferred: the novice's command acts.
    let novice = vec![0.5, 0.5];
    n.on_novice(command(0, 0, novice.clone()), t0, &mut out);
    n.on_observation(obs(0, 0), t0, &mut out);
    assert_eq!(out.requests.len(), 1);
    n.on_expert_deferred(deferral(0, 0), t0, &mut out);
    assert_eq!(out.commands[0].data, novice);
    assert_eq!(out.decisions[0].source, Source::Novice.code());
    assert_eq!(out.decisions[0].reason, REASON_EXPERT_DEFERRED);
    assert!(!out.decisions[0].query);
    // An invalid novice command (outside the bounds): the safe command instead.
    n.on_novice(command(0, 1, vec![3.0, 0.0]), t0, &mut out);
    n.on_observation(obs(0, 1), t0, &mut out);
    n.on_expert_deferred(deferral(0, 1), t0, &mut out);
    assert_eq!(out.commands[1].data, SAFE.to_vec());
    assert_eq!(out.decisions[1].source, Source::Fallback.code());
    assert_eq!(out.decisions[1].reason, REASON_EXPERT_DEFERRED);
    // And no novice at all: the safe command.
    n.on_observation(obs(0, 2), t0, &mut out);
    n.on_expert_deferred(deferral(0, 2), t0, &mut out);
    assert_eq!(out.commands[2].data, SAFE.to_vec());
    assert_eq!(n.arbiter().counters().idle_steps, 3);
    assert_eq!(n.queries_total(), 0);
}

#[test]
fn a_late_expert_answer_after_a_deferral_is_ignored() {
    let mut n = node(on_demand(&[]));
    let mut out = Captured::default();
    let t0 = Instant::now();
    n.on_observation(obs(0, 0), t0, &mut out);
    n.on_expert_deferred(deferral(0, 0), t0, &mut out);
    assert_eq!(out.decisions.len(), 1);
    let r = out.requests[0].clone();
    n.on_expert(command(0, 0, expert_action(&r.data)), t0, &mut out);
    assert_eq!(out.commands.len(), 1, "no second command for the step");
    assert_eq!(out.decisions.len(), 1);
    assert_eq!(n.queries_total(), 0);
    assert_eq!(n.arbiter().counters().stale_commands, 1);
    // A second deferral for it changes nothing either.
    n.on_expert_deferred(deferral(0, 0), t0, &mut out);
    assert_eq!(out.decisions.len(), 1);
    assert_eq!(n.arbiter().counters().deferrals_ignored, 1);
}

#[test]
fn a_deferral_for_another_step_is_ignored() {
    let mut n = node(on_demand(&[]));
    let mut out = Captured::default();
    let t0 = Instant::now();
    n.on_observation(obs(0, 0), t0, &mut out);
    let r = out.requests[0].clone();
    n.on_expert(command(0, 0, expert_action(&r.data)), t0, &mut out);
    n.on_observation(obs(0, 1), t0, &mut out);
    // The step done already, one not observed yet, another episode's: nothing happens.
    for (e, k) in [(0, 0), (0, 2), (1, 1)] {
        n.on_expert_deferred(deferral(e, k), t0, &mut out);
    }
    assert_eq!(out.decisions.len(), 1);
    assert_eq!(n.arbiter().counters().deferrals_ignored, 3);
    // The step waiting on the expert still takes its answer.
    let r = out.requests[1].clone();
    n.on_expert(command(0, 1, expert_action(&r.data)), t0, &mut out);
    assert_eq!(out.decisions.len(), 2);
    assert_eq!(out.decisions[1].source, Source::Expert.code());
    assert!(out.decisions[1].query);
    assert_eq!(n.arbiter().counters().idle_steps, 0);
    // A streamed expert is never asked: a deferral has nothing to complete.
    let mut s = node(settings(&[]));
    let mut out = Captured::default();
    s.on_observation(obs(0, 0), t0, &mut out);
    s.on_expert_deferred(deferral(0, 0), t0, &mut out);
    assert!(out.decisions.is_empty());
    assert_eq!(s.arbiter().counters().deferrals_ignored, 1);
}

#[test]
fn a_broken_state_is_asked_for_as_a_constraint() {
    let mut n = node(on_demand(&[("robot_name", "arm_7")]));
    let mut out = Captured::default();
    let t0 = Instant::now();
    let mut o = obs(0, 0);
    o.data[3] = f64::NAN;
    n.on_observation(o, t0, &mut out);
    assert_eq!(out.requests.len(), 1);
    assert!(out.requests[0].constraint);
    assert_eq!(out.requests[0].robot, "arm_7");
    // Deferred: the safe command, counted idle.
    n.on_expert_deferred(deferral(0, 0), t0, &mut out);
    assert_eq!(out.commands[0].data, SAFE.to_vec());
    assert_eq!(out.decisions[0].reason, REASON_EXPERT_DEFERRED);
    assert_eq!(n.arbiter().counters().idle_steps, 1);
}

#[test]
fn with_a_model_the_request_carries_the_gates_numbers() {
    // tau tiny: the trained model's UCB is above it, the expert is asked every step.
    let mut n = node(on_demand(&[("tau", "0.0001"), ("min_samples", "10")]));
    let mut out = Captured::default();
    let t0 = Instant::now();
    let answer = |n: &mut ArbiterNode, out: &mut Captured, seen: &mut usize| {
        while *seen < out.requests.len() {
            let r = out.requests[*seen].clone();
            *seen += 1;
            n.on_expert(command(r.episode, r.step, expert_action(&r.data)), t0, out);
        }
    };
    let mut seen = 0;
    n.on_episode(event(EpisodeEvent::START, 0, 0), t0, &mut out);
    for k in 0..20 {
        n.on_observation(obs(0, k), t0, &mut out);
        answer(&mut n, &mut out, &mut seen);
    }
    n.on_episode(event(EpisodeEvent::END, 0, 20), t0, &mut out);
    while let Some(job) = out.jobs.pop() {
        n.on_trained(job.run(), &mut out);
    }
    let version = n.arbiter().model_version();
    assert!(version > 0, "trained");
    n.on_episode(event(EpisodeEvent::START, 1, 0), t0, &mut out);
    let before = out.decisions.len();
    for k in 0..5 {
        let m = n.arbiter().model().unwrap().clone();
        n.on_novice(
            Command {
                model_version: version,
                ..command(1, k, m.novice.act(&common::state(1, k)))
            },
            t0,
            &mut out,
        );
        n.on_observation(obs(1, k), t0, &mut out);
        answer(&mut n, &mut out, &mut seen);
    }
    let asked: Vec<_> = out.requests.iter().filter(|r| r.episode == 1).collect();
    assert_eq!(asked.len(), 5);
    for (r, d) in asked.iter().zip(&out.decisions[before..]) {
        assert_eq!((r.step, d.reason.as_str()), (d.step, "ucb_above_tau"));
        assert!(r.ucb.is_finite() && r.sigma.is_finite() && r.sigma >= 0.0);
        assert_eq!(r.ucb, d.ucb);
        assert_eq!(r.sigma, d.sigma);
        assert_eq!(r.tau, 0.0001);
        assert!(r.ucb - r.tau > 0.0, "the margin the allocator ranks by");
        // BAgger estimates no risk; the state is fine.
        assert!(r.risk.is_nan() && !r.constraint);
        assert_eq!(r.robot, "robot_2");
    }
}
