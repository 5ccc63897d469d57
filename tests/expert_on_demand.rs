//! `expert_mode: on_demand` on the DDS-free node: the same lockstep runs in stream and on-demand
//! mode give the same Decisions, the expert is asked exactly where the gate needs it (its action
//! acts, or its label is wanted), a pending expert in real time gets the safe command and never
//! a novice command, and `arbiter/handover` changes only with who is in control.
//!
//! Training is real (the node's retrains run), so is the novice (the trained model's policy).

mod common;
use common::{event, expert_action, obs, settings, state, Captured};

fn node(s: Settings) -> ArbiterNode {
    common::node(s, None, None)
}

use std::time::{Duration, Instant};

use bagger::msgs::{Command, Decision, EpisodeEvent, ExpertRequest, Handover, Header, Source};
use bagger::ros::arbiter_node::ArbiterNode;
use bagger::ros::arbiter_params::Settings;

fn command(e: u32, k: u32, model_version: u64, data: Vec<f64>) -> Command {
    Command {
        header: Header::now("sim"),
        episode: e,
        step: k,
        model_version,
        data,
    }
}

/// The novice's command for `(e, k)`: the current model's policy, stamped with its version.
fn novice(n: &ArbiterNode, e: u32, k: u32) -> Option<Command> {
    let m = n.arbiter().model()?;
    Some(command(e, k, m.version, m.novice.act(&state(e, k))))
}

#[derive(Clone, Copy, PartialEq)]
enum Expert {
    /// Answers every observation (stream mode's expert).
    Stream,
    /// Answers each request once, at once (on demand).
    OnDemand,
}

/// Answers the requests handed out since `seen` (on demand).
fn answer(n: &mut ArbiterNode, out: &mut Captured, seen: &mut usize, now: Instant) {
    while *seen < out.requests.len() {
        let r = out.requests[*seen].clone();
        *seen += 1;
        n.on_expert(
            command(r.episode, r.step, 0, expert_action(&r.data)),
            now,
            out,
        );
    }
}

/// A lockstep run: per step the observation, the novice (with a model), the expert (streamed,
/// or answering the requests), then the timeouts; retrains run to completion after each END.
fn lockstep(s: Settings, expert: Expert, episodes: u32, steps: u32) -> (ArbiterNode, Captured) {
    let mut n = node(s);
    let mut out = Captured::default();
    let mut seen = 0;
    let t0 = Instant::now();
    for e in 0..episodes {
        n.on_episode(event(EpisodeEvent::START, e, 0), t0, &mut out);
        for k in 0..steps {
            let now = t0 + Duration::from_secs(u64::from(e * steps + k));
            n.on_observation(obs(e, k), now, &mut out);
            if expert == Expert::Stream {
                n.on_expert(command(e, k, 0, expert_action(&state(e, k))), now, &mut out);
            }
            answer(&mut n, &mut out, &mut seen, now);
            if let Some(c) = novice(&n, e, k) {
                n.on_novice(c, now, &mut out);
            }
            answer(&mut n, &mut out, &mut seen, now);
            n.on_deadline(now + Duration::from_millis(900), &mut out);
        }
        n.on_episode(event(EpisodeEvent::END, e, steps), t0, &mut out);
        while let Some(job) = out.jobs.pop() {
            n.on_trained(job.run(), &mut out);
        }
    }
    (n, out)
}

fn same_number(a: f64, b: f64) -> bool {
    (a.is_nan() && b.is_nan()) || (a - b).abs() <= 1e-9
}

fn assert_same_decisions(stream: &[Decision], on_demand: &[Decision]) {
    assert_eq!(stream.len(), on_demand.len());
    for (a, b) in stream.iter().zip(on_demand) {
        let at = (a.episode, a.step);
        assert_eq!(at, (b.episode, b.step));
        assert_eq!(a.source, b.source, "source at {at:?}");
        assert_eq!(a.query, b.query, "query at {at:?}");
        assert_eq!(a.reason, b.reason, "reason at {at:?}");
        assert_eq!(a.model_version, b.model_version, "model at {at:?}");
        assert!(
            same_number(a.ucb, b.ucb),
            "ucb at {at:?}: {} {}",
            a.ucb,
            b.ucb
        );
        assert!(same_number(a.mu, b.mu), "mu at {at:?}");
    }
}

/// Steps whose Decision needed the expert: it acted, or its label became a query.
fn needed(decisions: &[Decision]) -> Vec<(u32, u32)> {
    decisions
        .iter()
        .filter(|d| d.source == Source::Expert.code() || d.query)
        .map(|d| (d.episode, d.step))
        .collect()
}

fn check_gate(overrides: &[(&str, &str)]) -> (Captured, Captured) {
    let (episodes, steps) = (4, 30);
    let (_, stream) = lockstep(settings(overrides), Expert::Stream, episodes, steps);
    let mut od = overrides.to_vec();
    od.push(("expert_mode", "on_demand"));
    let (n, on_demand) = lockstep(settings(&od), Expert::OnDemand, episodes, steps);
    assert_same_decisions(&stream.decisions, &on_demand.decisions);
    let commands = |c: &Captured| {
        c.commands
            .iter()
            .map(|c| c.data.clone())
            .collect::<Vec<_>>()
    };
    assert_eq!(commands(&stream), commands(&on_demand), "the same commands");
    assert!(stream.requests.is_empty(), "stream mode asks nothing");
    // The expert computed exactly the actions the gate used: one per needed step.
    let asked: Vec<(u32, u32)> = on_demand
        .requests
        .iter()
        .map(|r| (r.episode, r.step))
        .collect();
    assert_eq!(asked, needed(&on_demand.decisions));
    assert_eq!(n.arbiter().counters().expert_requests, asked.len() as u64);
    // A label request is a step the novice acted in.
    for r in &on_demand.requests {
        let d = on_demand
            .decisions
            .iter()
            .find(|d| (d.episode, d.step) == (r.episode, r.step))
            .unwrap();
        let novice_acted = d.source == Source::Novice.code();
        assert_eq!(
            r.reason == ExpertRequest::REASON_LABEL,
            novice_acted,
            "{r:?}"
        );
        assert_eq!(r.data, state(r.episode, r.step));
    }
    (stream, on_demand)
}

#[test]
fn bagger_on_demand_decides_as_stream_and_asks_only_where_it_queries() {
    // tau 0.3: the novice acts in part of the steps once trained.
    let (_, od) = check_gate(&[("tau", "0.3"), ("min_samples", "10")]);
    let novice = od
        .decisions
        .iter()
        .filter(|d| d.source == Source::Novice.code())
        .count();
    assert!(novice > 0, "the novice acted (else nothing was saved)");
    assert_eq!(od.requests.len() + novice, od.decisions.len());
    assert!(od.requests.iter().all(|r| r.reason == "query"));
}

#[test]
fn dagger_on_demand_asks_every_step_for_its_labels() {
    let (_, od) = check_gate(&[("gate", "dagger"), ("dagger_beta_p", "0.5")]);
    assert_eq!(
        od.requests.len(),
        od.decisions.len(),
        "DAgger labels every state"
    );
    assert!(od.requests.iter().any(|r| r.reason == "label"));
    assert!(od.requests.iter().any(|r| r.reason == "query"));
}

#[test]
fn safedagger_and_expert_only_on_demand_decide_as_stream() {
    check_gate(&[("gate", "safedagger")]);
    let (_, od) = check_gate(&[("gate", "expert")]);
    // The expert alone, unlabelled: it acts every step, no query.
    assert_eq!(od.requests.len(), od.decisions.len());
}

#[test]
fn a_pending_expert_gets_the_safe_command_never_a_novice_command() {
    // Real time, DAgger at beta 0.5 (the expert is wanted at some steps while the novice has a
    // command), hold fallback (the one that could re-send a novice command).
    let s = settings(&[
        ("gate", "dagger"),
        ("dagger_beta_p", "0.5"),
        ("mode", "realtime"),
        ("expert_mode", "on_demand"),
        ("fallback", "hold"),
    ]);
    let mut n = node(s);
    let mut out = Captured::default();
    let mut seen = 0;
    let t0 = Instant::now();
    let period = Duration::from_millis(20);
    // Episode 0: the expert answers (D fills up, a model is trained).
    n.on_episode(event(EpisodeEvent::START, 0, 0), t0, &mut out);
    for k in 0..30 {
        let now = t0 + period * k;
        n.on_observation(obs(0, k), now, &mut out);
        answer(&mut n, &mut out, &mut seen, now);
        n.on_deadline(now + Duration::from_millis(15), &mut out);
    }
    n.on_episode(event(EpisodeEvent::END, 0, 30), t0, &mut out);
    while let Some(job) = out.jobs.pop() {
        n.on_trained(job.run(), &mut out);
    }
    assert!(n.arbiter().model().is_some());
    // Episode 1: the expert never answers; the novice always does.
    let first = out.decisions.len();
    let handovers_before = out.handovers.len();
    n.on_episode(event(EpisodeEvent::START, 1, 0), t0, &mut out);
    let t1 = t0 + Duration::from_secs(10);
    let mut novice_sent = Vec::new();
    for k in 0..40 {
        let now = t1 + period * k;
        n.on_observation(obs(1, k), now, &mut out);
        let c = novice(&n, 1, k).unwrap();
        novice_sent.push(c.data.clone());
        n.on_novice(c, now, &mut out);
        n.on_deadline(now + Duration::from_millis(15), &mut out);
    }
    let decisions = &out.decisions[first..];
    let commands = &out.commands[first..];
    assert_eq!(decisions.len(), 40);
    let mut fallbacks = 0;
    for (d, c) in decisions.iter().zip(commands) {
        let k = d.step as usize;
        if d.source == Source::Fallback.code() {
            fallbacks += 1;
            assert_eq!(c.data, vec![0.0, 0.0], "step {k}: the safe command");
            assert!(
                !novice_sent.contains(&c.data),
                "step {k}: a novice command held in the expert's place"
            );
        } else {
            assert_eq!(d.source, Source::Novice.code(), "step {k}");
            assert_eq!(c.data, novice_sent[k]);
        }
    }
    assert!(fallbacks > 0 && fallbacks < 40, "{fallbacks} fallbacks");
    // Each fallback step was asked for (a query: its action would have acted); the novice's
    // steps too (DAgger's label), and their label never came: not queries.
    let asked: Vec<u32> = out
        .requests
        .iter()
        .filter(|r| r.episode == 1)
        .map(|r| r.step)
        .collect();
    assert_eq!(asked, (0..40).collect::<Vec<_>>());
    assert!(decisions.iter().all(|d| !d.query));
    // The handover says the safe command is in control because the expert is pending, and
    // changes only when who is in control does.
    let hs = &out.handovers[handovers_before..];
    let safe: Vec<&Handover> = hs
        .iter()
        .filter(|h| h.in_control == Handover::IN_CONTROL_SAFE)
        .collect();
    assert!(!safe.is_empty());
    assert!(
        safe.iter().all(|h| h.reason == "expert_pending"),
        "{safe:?}"
    );
    let changes = decisions
        .windows(2)
        .filter(|w| w[0].source != w[1].source)
        .count();
    // The first decision of episode 1 changes control too unless episode 0 ended with the same.
    assert!(
        hs.len() == changes || hs.len() == changes + 1,
        "{} {changes}",
        hs.len()
    );
    for w in hs.windows(2) {
        assert_ne!(
            w[0].in_control, w[1].in_control,
            "a Handover without a change"
        );
    }
}

#[test]
fn handover_changes_only_with_who_is_in_control() {
    let (_, od) = lockstep(
        settings(&[("tau", "0.3"), ("expert_mode", "on_demand")]),
        Expert::OnDemand,
        3,
        30,
    );
    let who = |d: &Decision| Handover::in_control_of(Source::from_code(d.source).unwrap());
    let mut expected = Vec::new();
    let mut last = None;
    for d in &od.decisions {
        let w = who(d);
        if w != last {
            expected.push(((d.episode, d.step), w.unwrap()));
            last = w;
        }
    }
    let got: Vec<((u32, u32), u8)> = od
        .handovers
        .iter()
        .map(|h| ((h.episode, h.step), h.in_control))
        .collect();
    assert_eq!(got, expected);
    assert!(got.len() >= 2, "control changed hands: {got:?}");
}
