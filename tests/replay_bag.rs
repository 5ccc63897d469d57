//! Reading bags: types, topic resolution, step matching, and every kind of bad input.

mod replay_support;

use bagger::msgs::{Command, Float64MultiArray, JointState, Observation};
use bagger::replay::bag::{
    read_roles, read_roles_bytes, BagError, BagOptions, JointField, MsgType,
};
use bagger::replay::steps::assemble_steps;
use replay_support::*;

fn opts() -> BagOptions {
    BagOptions::default()
}

fn one_line(e: &BagError, path: &str) -> String {
    let s = e.to_string();
    assert!(!s.contains('\n'), "multi-line error: {s}");
    assert!(s.starts_with(path), "error does not name the file: {s}");
    s
}

#[test]
fn bagger_types_match_by_episode_and_step() {
    let bytes = bagger_bag(3, 40, Some(4096));
    let bag = read_roles_bytes("a.mcap", &bytes, &opts()).unwrap();
    assert!(!bag.truncated, "{:?}", bag.warnings);
    assert_eq!(bag.observations.len(), 120);
    assert_eq!(bag.observation_topic.as_deref(), Some("/observation"));
    let steps = assemble_steps(&bag, 0, &opts());
    assert_eq!(steps.len(), 120);
    for s in &steps {
        let st = state(s.episode, s.step);
        assert_eq!(s.state, st);
        assert_eq!(s.novice.as_deref(), Some(novice_action(&st).as_slice()));
        assert_eq!(s.expert.as_deref(), Some(expert_action(&st).as_slice()));
    }
    assert_eq!((steps[41].episode, steps[41].step), (1, 1));
}

#[test]
fn reads_from_disk_and_names_missing_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("b.mcap");
    std::fs::write(&p, bagger_bag(1, 5, None)).unwrap();
    assert_eq!(read_roles(&p, &opts()).unwrap().observations.len(), 5);
    let missing = dir.path().join("nope.mcap");
    let e = read_roles(&missing, &opts()).unwrap_err();
    one_line(&e, &missing.display().to_string());
    assert!(matches!(e, BagError::Io { .. }));
}

#[test]
fn float64_arrays_match_by_time_within_tolerance() {
    let mut b = BagBuilder::chunked(2048);
    let obs = b.channel::<Float64MultiArray>("/robot/state");
    let nov = b.channel::<Float64MultiArray>("/robot/novice_cmd");
    let exp = b.channel::<Float64MultiArray>("/robot/expert_cmd");
    for k in 0..50u32 {
        let t = T0_NS + k as u64 * DT_NS;
        let s = state(0, k);
        b.write(obs, t, &f64_array(s.clone()));
        b.write(nov, t + 3_000_000, &f64_array(novice_action(&s)));
        // The expert answers late at every 10th step: beyond the tolerance, so unmatched.
        let late = if k % 10 == 9 { 15_000_000 } else { 4_000_000 };
        b.write(exp, t + late, &f64_array(expert_action(&s)));
    }
    let bytes = b.finish();
    let o = BagOptions {
        observation_topic: "/robot/state".into(),
        novice_topic: "robot/novice_cmd".into(),
        expert_topic: "expert_cmd".into(), // namespaced match
        match_tolerance_ns: 10_000_000,
        ..opts()
    };
    let bag = read_roles_bytes("f.mcap", &bytes, &o).unwrap();
    assert_eq!(bag.expert_topic.as_deref(), Some("/robot/expert_cmd"));
    let steps = assemble_steps(&bag, 7, &o);
    assert_eq!(steps.len(), 50);
    for (k, s) in steps.iter().enumerate() {
        assert_eq!((s.episode, s.step), (7, k as u32));
        let st = state(0, k as u32);
        assert_eq!(s.novice.as_deref(), Some(novice_action(&st).as_slice()));
        if k % 10 == 9 {
            assert_eq!(s.expert, None, "step {k}");
        } else {
            assert_eq!(s.expert.as_deref(), Some(expert_action(&st).as_slice()));
        }
    }
}

#[test]
fn joint_state_fields_and_big_endian() {
    let mut b = BagBuilder::unchunked();
    let obs = b.channel::<JointState>("/joint_states");
    let exp = b.channel::<JointState>("/expert/command");
    for k in 0..10u32 {
        let t = T0_NS + k as u64 * DT_NS;
        b.write(
            obs,
            t,
            &joint_state(t, vec![k as f64, 1.0], vec![0.5, -(k as f64)]),
        );
        // Big-endian CDR (encapsulation 0x0000) for the expert.
        let js = joint_state(t, vec![2.0 * k as f64, 0.0], vec![]);
        let mut data = vec![0x00, 0x00, 0x00, 0x00];
        data.extend(cdr_encoding::to_vec::<_, byteorder::BigEndian>(&js).unwrap());
        b.raw(exp, t + 1_000_000, &data);
    }
    let bytes = b.finish();
    let o = BagOptions {
        observation_topic: "joint_states".into(),
        joint_fields: vec![JointField::Position, JointField::Velocity],
        ..opts()
    };
    let bag = read_roles_bytes("j.mcap", &bytes, &o).unwrap();
    let steps = assemble_steps(&bag, 0, &o);
    assert_eq!(steps.len(), 10);
    assert_eq!(steps[3].state, vec![3.0, 1.0, 0.5, -3.0]);
    assert_eq!(steps[3].expert, Some(vec![6.0, 0.0]));
    assert_eq!(steps[3].novice, None);
}

#[test]
fn truncated_bag_replays_everything_before_the_cut() {
    let full = bagger_bag(2, 100, Some(2048));
    let whole = read_roles_bytes("t.mcap", &full, &opts()).unwrap();
    for frac in [0.3, 0.55, 0.8, 0.97] {
        let cut = &full[..(full.len() as f64 * frac) as usize];
        let bag = read_roles_bytes("t.mcap", cut, &opts()).unwrap();
        assert!(bag.truncated);
        assert_eq!(bag.warnings.len(), 1, "{:?}", bag.warnings);
        assert!(bag.warnings[0].starts_with("t.mcap: file is cut off"));
        let n = bag.observations.len();
        assert!(n > 0 && n < 200 || frac > 0.9, "frac {frac}: {n}");
        assert_eq!(bag.observations[..], whole.observations[..n], "a prefix");
        // Every step before the cut keeps its matched commands where they made it to disk.
        let steps = assemble_steps(&bag, 0, &opts());
        assert_eq!(steps.len(), n);
    }
    // Unchunked: a cut mid-record drops only that record.
    let full = bagger_bag(1, 60, None);
    let cut = &full[..full.len() / 2];
    let bag = read_roles_bytes("u.mcap", cut, &opts()).unwrap();
    assert!(bag.truncated);
    assert!(bag.observations.len() >= 25, "{}", bag.observations.len());
}

#[test]
fn cut_before_any_message_is_an_error() {
    let full = bagger_bag(1, 10, Some(1 << 20));
    // One chunk holds everything; a cut inside it leaves no complete message.
    let chunk = (0..full.len() - 9)
        .find(|&i| full[i] == 0x06 && looks_like_chunk(&full, i))
        .unwrap();
    let cut = &full[..chunk + 40];
    let e = read_roles_bytes("c.mcap", cut, &opts()).unwrap_err();
    let s = one_line(&e, "c.mcap");
    assert!(matches!(e, BagError::NoMessages { .. }), "{s}");
}

#[test]
fn corrupt_chunk_is_a_one_line_error() {
    let full = bagger_bag(2, 100, Some(2048));
    // Corrupt a byte inside the third chunk's records (chunk opcode 0x06).
    let chunks: Vec<usize> = (0..full.len() - 9)
        .filter(|&i| full[i] == 0x06 && looks_like_chunk(&full, i))
        .collect();
    assert!(chunks.len() > 3, "{}", chunks.len());
    let mut bad = full.clone();
    let at = chunks[2] + 200;
    bad[at] ^= 0x5A;
    let e = read_roles_bytes("x.mcap", &bad, &opts()).unwrap_err();
    let s = one_line(&e, "x.mcap");
    assert!(matches!(e, BagError::Corrupt { .. }), "{s}");
    assert!(s.contains("corrupt"), "{s}");
}

/// A chunk record: opcode 6, u64 length, then start/end times inside the bag's range.
fn looks_like_chunk(b: &[u8], i: usize) -> bool {
    let len = u64::from_le_bytes(b[i + 1..i + 9].try_into().unwrap());
    if len < 40 || i as u64 + 9 + len > b.len() as u64 {
        return false;
    }
    let start = u64::from_le_bytes(b[i + 9..i + 17].try_into().unwrap());
    (T0_NS..T0_NS + 1_000_000_000_000).contains(&start)
}

#[test]
fn missing_schema_is_a_one_line_error() {
    let mut full = bagger_bag(1, 10, None);
    // Renumber the data section's Observation schema record so the channel's id points nowhere.
    let name = b"bagger_msgs/msg/Observation";
    let pos = full.windows(name.len()).position(|w| w == name).unwrap();
    let id_at = pos - 4 - 2;
    assert_eq!(&full[id_at..id_at + 2], &1u16.to_le_bytes());
    full[id_at..id_at + 2].copy_from_slice(&77u16.to_le_bytes());
    let e = read_roles_bytes("m.mcap", &full, &opts()).unwrap_err();
    let s = one_line(&e, "m.mcap");
    assert!(
        matches!(e, BagError::MissingSchema { schema_id: 1, .. }),
        "{s}"
    );
    assert!(s.contains("missing schema"));
}

#[test]
fn channel_without_schema_needs_a_type() {
    let mut b = BagBuilder::unchunked();
    let obs = b.channel_no_schema("/observation");
    for k in 0..5u32 {
        b.write(obs, T0_NS + k as u64, &f64_array(vec![k as f64; 3]));
    }
    let bytes = b.finish();
    let e = read_roles_bytes("n.mcap", &bytes, &opts()).unwrap_err();
    let s = one_line(&e, "n.mcap");
    assert!(matches!(e, BagError::NoSchema { .. }), "{s}");
    let o = BagOptions {
        observation_type: Some(MsgType::Float64MultiArray),
        ..opts()
    };
    let bag = read_roles_bytes("n.mcap", &bytes, &o).unwrap();
    assert_eq!(bag.observations[4].data, vec![4.0; 3]);
}

#[test]
fn unknown_type_is_a_one_line_error() {
    let mut b = BagBuilder::unchunked();
    let obs = b.channel_named(
        "/observation",
        "geometry_msgs/msg/Twist",
        "Vector3 linear\nVector3 angular\n",
    );
    b.raw(obs, T0_NS, &[0, 1, 0, 0, 0, 0, 0, 0]);
    let bytes = b.finish();
    let e = read_roles_bytes("u.mcap", &bytes, &opts()).unwrap_err();
    let s = one_line(&e, "u.mcap");
    assert!(matches!(e, BagError::UnknownType { .. }), "{s}");
    assert!(
        s.contains("geometry_msgs/msg/Twist") && s.contains("std_msgs/Float64MultiArray"),
        "{s}"
    );
    // A type forced against the schema is refused too.
    let mut b = BagBuilder::unchunked();
    let obs = b.channel::<Observation>("/observation");
    b.write(obs, T0_NS, &Observation::default());
    let bytes = b.finish();
    let o = BagOptions {
        observation_type: Some(MsgType::JointState),
        ..opts()
    };
    let e = read_roles_bytes("v.mcap", &bytes, &o).unwrap_err();
    assert!(
        matches!(e, BagError::TypeMismatch { .. }),
        "{}",
        one_line(&e, "v.mcap")
    );
}

#[test]
fn empty_and_non_mcap_files() {
    let e = read_roles_bytes("e.mcap", &[], &opts()).unwrap_err();
    assert!(
        matches!(e, BagError::EmptyFile { .. }),
        "{}",
        one_line(&e, "e.mcap")
    );
    let b = BagBuilder::chunked(1024);
    let bytes = b.finish();
    let e = read_roles_bytes("z.mcap", &bytes, &opts()).unwrap_err();
    assert!(
        matches!(e, BagError::NoMessages { .. }),
        "{}",
        one_line(&e, "z.mcap")
    );
    let e = read_roles_bytes("r.mcap", b"not a bag at all, just text\n", &opts()).unwrap_err();
    assert!(
        matches!(e, BagError::NotMcap { .. }),
        "{}",
        one_line(&e, "r.mcap")
    );
}

#[test]
fn no_observation_topic_lists_the_topics() {
    let mut b = BagBuilder::unchunked();
    let c = b.channel::<Command>("/cmd_vel_like");
    b.write(c, T0_NS, &Command::default());
    let bytes = b.finish();
    let e = read_roles_bytes("o.mcap", &bytes, &opts()).unwrap_err();
    let s = one_line(&e, "o.mcap");
    assert!(matches!(e, BagError::NoTopic { .. }), "{s}");
    assert!(s.contains("/cmd_vel_like [bagger_msgs/msg/Command]"), "{s}");
}

#[test]
fn two_namespaces_are_ambiguous() {
    let mut b = BagBuilder::unchunked();
    let a = b.channel::<Observation>("/robot1/observation");
    let c = b.channel::<Observation>("/robot2/observation");
    b.write(a, T0_NS, &Observation::default());
    b.write(c, T0_NS, &Observation::default());
    let bytes = b.finish();
    let e = read_roles_bytes("a.mcap", &bytes, &opts()).unwrap_err();
    let s = one_line(&e, "a.mcap");
    assert!(
        s.contains("/robot1/observation, /robot2/observation"),
        "{s}"
    );
    let o = BagOptions {
        observation_topic: "/robot2/observation".into(),
        ..opts()
    };
    assert_eq!(
        read_roles_bytes("a.mcap", &bytes, &o)
            .unwrap()
            .observations
            .len(),
        1
    );
}

#[test]
fn undecodable_messages_are_skipped_and_counted() {
    let mut b = BagBuilder::unchunked();
    let obs = b.channel::<Observation>("/observation");
    for k in 0..10u32 {
        if k == 4 {
            b.raw(obs, T0_NS + k as u64, &[0, 1, 0, 0, 9, 9]); // short body
        } else if k == 6 {
            b.raw(obs, T0_NS + k as u64, &[0, 7, 0, 0, 0, 0, 0, 0]); // XCDR2 header
        } else {
            b.write(
                obs,
                T0_NS + k as u64,
                &Observation {
                    step: k,
                    ..Default::default()
                },
            );
        }
    }
    let bytes = b.finish();
    let bag = read_roles_bytes("d.mcap", &bytes, &opts()).unwrap();
    assert_eq!(bag.observations.len(), 8);
    assert_eq!(bag.warnings.len(), 1);
    assert!(
        bag.warnings[0].contains("skipped 2 of 10"),
        "{}",
        bag.warnings[0]
    );
}
