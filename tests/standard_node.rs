//! The io-standard front (`src/ros/standard_node.rs`) driven without DDS, on a real
//! `ArbiterNode` (gate, recording and training real): steps numbered by the front, one
//! command per tick, the freshest commands in timer mode, the lock, episodes framed by the
//! Trigger services and by the `episode` topic.

mod common;
use common::Captured;

use std::path::Path;
use std::time::{Duration, Instant};

use bagger::msgs::{EpisodeEvent, Header, Source};
use bagger::record::read_queries;
use bagger::ros::arbiter_node::ArbiterNode;
use bagger::ros::arbiter_params::{param_specs, Settings};
use bagger::ros::params::ParamSet;
use bagger::ros::standard_io::AdapterError;
use bagger::ros::standard_node::StandardFront;

const OBS: usize = 8;

fn settings(overrides: &[(&str, &str)]) -> Settings {
    let mut all = vec![
        ("io", "standard"),
        ("obs_dim", "8"),
        ("state_joints", "[joint0, joint1, target_x, target_y]"),
    ];
    all.extend_from_slice(overrides);
    common::settings(&all)
}

fn setup(overrides: &[(&str, &str)], record: Option<&Path>) -> (ArbiterNode, StandardFront) {
    let s = settings(overrides);
    let cfg = s.standard.clone();
    let node = common::node(s, record, None);
    let front = StandardFront::new(cfg, &node);
    (node, front)
}

fn state(k: u32) -> Vec<f64> {
    (0..OBS)
        .map(|i| ((f64::from(k) * 7.0 + i as f64) * 0.37).sin())
        .collect()
}

fn expert_action(k: u32) -> Vec<f64> {
    let s = state(k);
    vec![
        (0.8 * s[0]).clamp(-1.0, 1.0),
        (-0.5 * s[1]).clamp(-1.0, 1.0),
    ]
}

fn ms(t0: Instant, m: u64) -> Instant {
    t0 + Duration::from_millis(m)
}

#[test]
fn services_frame_episodes_and_every_state_gets_one_command() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("rec");
    let (mut n, mut f) = setup(&[], Some(&bag));
    let mut out = Captured::default();
    let t0 = Instant::now();

    // Outside an episode: the safe command, no Decision.
    f.on_state(&mut n, Ok(state(0)), None, t0, &mut out);
    assert_eq!(out.commands.len(), 1);
    assert_eq!(out.commands[0].data, [0.0, 0.0]);
    assert!(out.decisions.is_empty());
    assert!(!f.end_episode(&mut n, t0, &mut out).success);

    for e in 0..2u32 {
        let a = f.start_episode(&mut n, ms(t0, 1), &mut out);
        assert!(a.success, "{a:?}");
        assert_eq!(a.message, format!("episode {e} started"));
        assert!(
            !f.start_episode(&mut n, ms(t0, 1), &mut out).success,
            "one open episode"
        );
        let (c0, d0) = (out.commands.len(), out.decisions.len());
        for k in 0..5u32 {
            let now = ms(t0, 10 + u64::from(k) * 20);
            f.on_state(&mut n, Ok(state(k)), None, now, &mut out);
            // No model yet: the expert acts, as soon as its command arrives after the state.
            f.on_expert(&mut n, expert_action(k), None, now, &mut out);
            // A second expert command for the same step is a duplicate: nothing more goes out.
            f.on_expert(&mut n, expert_action(k), None, now, &mut out);
        }
        f.on_return(-3.5);
        let a = f.end_episode(&mut n, ms(t0, 200), &mut out);
        assert!(a.success);
        assert_eq!(
            a.message,
            format!("episode {e} ended after 5 steps, return -3.5")
        );
        let cmds = &out.commands[c0..];
        let decs = &out.decisions[d0..];
        assert_eq!(cmds.len(), 5, "one command per state");
        assert_eq!(decs.len(), 5);
        for (k, (c, d)) in cmds.iter().zip(decs).enumerate() {
            assert_eq!((c.episode, c.step), (e, k as u32));
            assert_eq!(c.data, expert_action(k as u32));
            assert_eq!(d.source, Source::Expert.code());
            assert!(d.query, "acknowledged: recorded");
        }
        // Lockstep: a retrain (10 queries after episode 1) before the status says so.
        for job in std::mem::take(&mut out.jobs) {
            n.on_trained(job.run(), &mut out);
        }
        assert_eq!(
            out.statuses.last().unwrap().last_episode_processed,
            i64::from(e)
        );
    }
    assert!(
        n.arbiter().model_version() >= 1,
        "retrained between episodes: {:?}",
        out.statuses.last()
    );
    n.shutdown(ms(t0, 300), &mut out);
    let (queries, _) = read_queries(&bag).unwrap();
    assert_eq!(queries.len(), 10, "every query of both episodes on disk");
    assert!(queries.iter().all(|q| q.observation.len() == OBS));
}

#[test]
fn a_missing_expert_or_a_bad_state_gives_the_safe_command() {
    let (mut n, mut f) = setup(&[], None);
    let mut out = Captured::default();
    let t0 = Instant::now();
    f.start_episode(&mut n, t0, &mut out);
    f.on_state(&mut n, Ok(state(0)), None, t0, &mut out);
    // The expert never answers: at its timeout (500 ms) the fallback.
    assert!(n.next_deadline().is_some());
    f.on_deadline(&mut n, ms(t0, 501), &mut out);
    assert_eq!(out.commands.len(), 1);
    assert_eq!(out.decisions[0].source, Source::Fallback.code());
    assert_eq!(out.decisions[0].reason, "expert_missing");
    // A JointState without a configured joint: the safe command, no step, no Decision.
    f.on_state(
        &mut n,
        Err(AdapterError::MissingJoint("target_y".into())),
        None,
        ms(t0, 520),
        &mut out,
    );
    assert_eq!(out.commands.len(), 2);
    assert_eq!(out.commands[1].data, [0.0, 0.0]);
    assert_eq!(out.decisions.len(), 1);
    assert_eq!(f.counts().bad_state, 1);
    // The next state is step 1 (the bad message opened no step).
    f.on_state(&mut n, Ok(state(1)), None, ms(t0, 540), &mut out);
    f.on_expert(&mut n, expert_action(1), None, ms(t0, 541), &mut out);
    assert_eq!((out.decisions[1].episode, out.decisions[1].step), (0, 1));
}

#[test]
fn the_lock_forces_the_safe_command_while_set_and_when_silent() {
    let (mut n, mut f) = setup(
        &[
            ("lock_topic", "lock"),
            ("lock_timeout_ms", "100.0"),
            ("fallback", "safe_command"),
            ("safe_command", "[0.25, -0.25]"),
        ],
        None,
    );
    let mut out = Captured::default();
    let t0 = Instant::now();
    f.start_episode(&mut n, t0, &mut out);
    let step = |f: &mut StandardFront, n: &mut ArbiterNode, out: &mut Captured, k: u32, at| {
        f.on_state(n, Ok(state(k)), None, at, out);
        f.on_expert(n, expert_action(k), None, at, out);
        (
            out.commands.last().unwrap().data.clone(),
            out.decisions.last().unwrap().clone(),
        )
    };
    // Never heard from the lock's publisher: locked (as twist_mux).
    let (c, d) = step(&mut f, &mut n, &mut out, 0, ms(t0, 1));
    assert_eq!(c, [0.25, -0.25]);
    assert_eq!(
        (d.source, d.reason.as_str()),
        (Source::Fallback.code(), "locked")
    );
    assert!(d.query, "the expert's label is still recorded while locked");
    // Released: the expert's command goes out.
    f.on_lock(false, ms(t0, 10));
    let (c, d) = step(&mut f, &mut n, &mut out, 1, ms(t0, 20));
    assert_eq!(c, expert_action(1));
    assert_eq!(d.source, Source::Expert.code());
    // Set.
    f.on_lock(true, ms(t0, 30));
    let (c, d) = step(&mut f, &mut n, &mut out, 2, ms(t0, 40));
    assert_eq!((c, d.reason.as_str()), (vec![0.25, -0.25], "locked"));
    // Released, then silent past the timeout.
    f.on_lock(false, ms(t0, 50));
    let (c, _) = step(&mut f, &mut n, &mut out, 3, ms(t0, 140));
    assert_eq!(c, expert_action(3), "90 ms of silence: not yet");
    let (c, d) = step(&mut f, &mut n, &mut out, 4, ms(t0, 160));
    assert_eq!((c, d.reason.as_str()), (vec![0.25, -0.25], "locked"));
    assert_eq!(
        out.commands.len(),
        5,
        "one command per state, locked or not"
    );
}

#[test]
fn timer_ticks_take_the_freshest_commands_within_their_timeouts() {
    let (mut n, mut f) = setup(
        &[
            ("tick", "timer"),
            ("control_rate_hz", "100.0"),
            ("state_timeout_ms", "30.0"),
            ("expert_timeout_ms", "25.0"),
        ],
        None,
    );
    let mut out = Captured::default();
    let t0 = Instant::now();
    // No state yet, no episode: the safe command per tick.
    f.on_timer(&mut n, t0, &mut out);
    assert_eq!(out.commands.len(), 1);
    f.start_episode(&mut n, t0, &mut out);
    f.on_state(&mut n, Ok(state(0)), None, ms(t0, 1), &mut out);
    assert_eq!(out.commands.len(), 1, "a state is no tick in timer mode");
    f.on_expert(&mut n, vec![0.5, 0.5], None, ms(t0, 2), &mut out);
    f.on_expert(&mut n, vec![0.1, 0.2], None, ms(t0, 3), &mut out);
    // Tick: the freshest expert command, decided at once.
    f.on_timer(&mut n, ms(t0, 10), &mut out);
    assert_eq!(out.commands.len(), 2);
    assert_eq!(out.commands[1].data, [0.1, 0.2]);
    assert_eq!((out.commands[1].episode, out.commands[1].step), (0, 0));
    // The same command is still within 25 ms at the next tick: step 1 uses it too.
    f.on_timer(&mut n, ms(t0, 20), &mut out);
    assert_eq!(out.commands[2].data, [0.1, 0.2]);
    assert_eq!(out.decisions[1].step, 1);
    // 30 ms after the expert's last command: stale, the fallback (with a Decision).
    f.on_timer(&mut n, ms(t0, 30), &mut out);
    assert_eq!(out.commands[3].data, [0.0, 0.0]);
    assert_eq!(out.decisions[2].reason, "expert_missing");
    // The state is 39 ms old at 40 ms: stale, the safe command without a step.
    f.on_timer(&mut n, ms(t0, 40), &mut out);
    assert_eq!(out.commands.len(), 5);
    assert_eq!(out.decisions.len(), 3);
    assert_eq!(f.counts().bad_state, 1);
    assert_eq!(f.counts().ticks, 5);
}

#[test]
fn the_episode_topic_still_frames_episodes() {
    let (mut n, mut f) = setup(&[], None);
    let mut out = Captured::default();
    let t0 = Instant::now();
    let ev = |kind, e| EpisodeEvent {
        header: Header::now(""),
        kind,
        episode: e,
        episode_return: 1.0,
        length: 1,
    };
    f.on_episode(&mut n, ev(EpisodeEvent::START, 5), t0, &mut out);
    f.on_state(&mut n, Ok(state(0)), None, t0, &mut out);
    f.on_expert(&mut n, expert_action(0), None, t0, &mut out);
    assert_eq!((out.decisions[0].episode, out.decisions[0].step), (5, 0));
    f.on_episode(&mut n, ev(EpisodeEvent::END, 5), ms(t0, 5), &mut out);
    assert_eq!(f.episode(), None);
    let a = f.start_episode(&mut n, ms(t0, 6), &mut out);
    assert_eq!(a.message, "episode 6 started");
    assert_eq!(out.statuses.last().unwrap().last_episode_processed, 5);
}

#[test]
fn bad_standard_parameters_are_refused_naming_them() {
    let refused = |o: &[(&str, &str)]| {
        let p = ParamSet::load(&param_specs(), &common::overrides(o), "/bagger_arbiter");
        match p.map_err(|e| e.to_string()).and_then(|p| {
            Settings::from_params(&p)
                .map(|_| ())
                .map_err(|e| e.to_string())
        }) {
            Ok(()) => panic!("{o:?} accepted"),
            Err(e) => e,
        }
    };
    let e = refused(&[("state_joints", "[a, b, c]"), ("obs_dim", "8")]);
    assert!(
        e.starts_with("parameter state_joints, state_fields, obs_dim: "),
        "{e}"
    );
    let e = refused(&[("state_fields", "[position, torque]")]);
    assert!(
        e.contains("\"torque\" is not one of position|velocity|effort"),
        "{e}"
    );
    let e = refused(&[
        ("command_type", "twist"),
        ("act_dim", "4"),
        ("action_low", "[-1.0, -1.0, -1.0, -1.0]"),
        ("action_high", "[1.0, 1.0, 1.0, 1.0]"),
    ]);
    assert!(e.starts_with("parameter command_type, act_dim: "), "{e}");
    let e = refused(&[("tick", "sometimes")]);
    assert!(e.starts_with("parameter tick: "), "{e}");
    let e = refused(&[("control_rate_hz", "0.0")]);
    assert!(e.starts_with("parameter control_rate_hz: "), "{e}");
}

#[test]
fn a_command_sent_before_the_state_does_not_answer_it() {
    let (mut n, mut f) = setup(&[], None);
    let mut out = Captured::default();
    let t0 = Instant::now();
    f.start_episode(&mut n, t0, &mut out);
    f.on_state(&mut n, Ok(state(0)), Some(1_000), t0, &mut out);
    f.on_expert(&mut n, expert_action(0), Some(1_500), ms(t0, 1), &mut out);
    // State 1 sent at 2000 ns; the expert's late answer to state 0 (sent at 1900) arrives
    // after it: not step 1's label.
    f.on_state(&mut n, Ok(state(1)), Some(2_000), ms(t0, 2), &mut out);
    f.on_expert(&mut n, vec![0.9, 0.9], Some(1_900), ms(t0, 3), &mut out);
    assert_eq!(out.decisions.len(), 1);
    assert_eq!(f.counts().sent_before_state, 1);
    f.on_expert(&mut n, expert_action(1), Some(2_100), ms(t0, 4), &mut out);
    assert_eq!(out.decisions.len(), 2);
    assert_eq!(out.commands[1].data, expert_action(1));
}

#[test]
fn an_answer_taken_before_its_state_is_matched_to_it() {
    let (mut n, mut f) = setup(&[], None);
    let mut out = Captured::default();
    let t0 = Instant::now();
    f.start_episode(&mut n, t0, &mut out);
    f.on_state(&mut n, Ok(state(0)), Some(1_000), t0, &mut out);
    f.on_expert(&mut n, expert_action(0), Some(1_500), ms(t0, 1), &mut out);
    // The expert's answer to state 1 (sent at 2100) is taken before state 1 (sent at 2000).
    f.on_expert(&mut n, expert_action(1), Some(2_100), ms(t0, 2), &mut out);
    assert_eq!(out.decisions.len(), 1, "step 0 is done; nothing waits");
    f.on_state(&mut n, Ok(state(1)), Some(2_000), ms(t0, 3), &mut out);
    assert_eq!(out.decisions.len(), 2, "decided as the state came");
    assert_eq!(out.commands[1].data, expert_action(1));
    assert!(out.decisions[1].query);
    // An early command sent before the next state (a late answer) is not taken for it.
    f.on_expert(&mut n, vec![0.9, 0.9], Some(2_500), ms(t0, 4), &mut out);
    f.on_state(&mut n, Ok(state(2)), Some(3_000), ms(t0, 5), &mut out);
    assert_eq!(out.decisions.len(), 2);
    f.on_expert(&mut n, expert_action(2), Some(3_100), ms(t0, 6), &mut out);
    assert_eq!(out.commands[2].data, expert_action(2));
}
