//! A bag written by an independent tool, `rosbags` (Python), with std_msgs/Float64MultiArray
//! topics, reads back bit for bit and replays to the decisions the same model gives in-process.
//!
//! Needs the project venv (`.venv`, made by launch_scripts/setup.sh) with `rosbags` in it.

use std::path::{Path, PathBuf};
use std::process::Command;

use bagger::replay::bag::{read_roles, BagOptions};
use bagger::replay::steps::assemble_steps;

fn python() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    assert!(
        p.exists(),
        "{} missing: run launch_scripts/setup.sh",
        p.display()
    );
    p
}

pub struct Spec {
    pub states: Vec<Vec<f64>>,
    pub novice: Vec<Vec<f64>>,
    pub expert: Vec<Vec<f64>>,
    pub t0: u64,
    pub dt: u64,
}

/// States with awkward values (negative zero, subnormal, large), to check decoding bit for bit.
fn spec(n: usize) -> Spec {
    let states: Vec<Vec<f64>> = (0..n)
        .map(|k| {
            let mut s: Vec<f64> = (0..11)
                .map(|i| ((k * 11 + i) as f64 * 0.731).sin() * 1.7)
                .collect();
            if k == 3 {
                s[0] = -0.0;
                s[1] = 5e-324;
                s[2] = 1e300;
            }
            s
        })
        .collect();
    let expert: Vec<Vec<f64>> = states
        .iter()
        .map(|s| vec![(s[0] - s[3]).tanh(), (s[1] * s[2]).tanh()])
        .collect();
    let novice: Vec<Vec<f64>> = expert
        .iter()
        .zip(&states)
        .map(|(a, s)| vec![a[0] + 0.3 * s[5], a[1] - 0.2 * s[6]])
        .collect();
    Spec {
        states,
        novice,
        expert,
        t0: 1_700_000_000_000_000_000,
        dt: 20_000_000,
    }
}

fn write_with_rosbags(dir: &Path, s: &Spec) -> PathBuf {
    let json = serde_json::json!({
        "t0_ns": s.t0, "dt_ns": s.dt, "states": s.states, "novice": s.novice, "expert": s.expert,
    });
    let spec_path = dir.join("spec.json");
    std::fs::write(&spec_path, serde_json::to_vec(&json).unwrap()).unwrap();
    let bag = dir.join("rosbags_bag");
    let out = Command::new(python())
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/test_replay_rosbags.py"))
        .arg("write")
        .arg(&bag)
        .arg(&spec_path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "rosbags writer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    bag
}

#[test]
fn rosbags_float64_bag_reads_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let s = spec(300);
    let bag = write_with_rosbags(dir.path(), &s);
    let o = BagOptions::default();
    let contents = read_roles(&bag, &o).unwrap();
    assert!(!contents.truncated, "{:?}", contents.warnings);
    assert!(contents.warnings.is_empty(), "{:?}", contents.warnings);
    let steps = assemble_steps(&contents, 0, &o);
    assert_eq!(steps.len(), 300);
    for (k, st) in steps.iter().enumerate() {
        assert_eq!(st.log_time, s.t0 + k as u64 * s.dt);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&st.state), bits(&s.states[k]), "step {k}");
        assert_eq!(bits(st.novice.as_deref().unwrap()), bits(&s.novice[k]));
        assert_eq!(bits(st.expert.as_deref().unwrap()), bits(&s.expert[k]));
    }
}

#[test]
fn rosbags_bag_replays_to_the_in_process_decisions() {
    use bagger::core::dataset::Dataset;
    use bagger::core::gate::{build_gate, GateConfig, StepInput};
    use bagger::core::learner::{Learner, LearnerConfig};
    use bagger::replay::engine::{replay, NoviceSource};

    let dir = tempfile::tempdir().unwrap();
    let s = spec(400);
    let bag = write_with_rosbags(dir.path(), &s);
    // One model, trained in-process on the first 200 (state, expert) pairs.
    let mut data = Dataset::new(11, 2);
    for k in 0..200 {
        if k != 3 {
            data.push(&s.states[k], &s.expert[k]).unwrap();
        }
    }
    let (model, _) = Learner::new(LearnerConfig::default())
        .train(&data, 1, 11)
        .unwrap();
    for tau in [0.05, 0.15, 0.4] {
        let cfg = GateConfig {
            tau,
            seed: 99,
            ..GateConfig::default()
        };
        let gate = build_gate(&cfg).unwrap();
        // From the bag.
        let o = BagOptions::default();
        let steps = assemble_steps(&read_roles(&bag, &o).unwrap(), 0, &o);
        let from_bag = replay(
            gate.as_ref(),
            Some(&model),
            &steps,
            NoviceSource::Auto,
            true,
            &mut |_| {},
        );
        // In-process, on the vectors the bag was written from.
        let mut novice_acts = 0;
        for (k, fb) in from_bag.iter().enumerate() {
            let input = StepInput {
                episode: 0,
                step: k as u32,
                state: &s.states[k],
                novice: Some(&s.novice[k]),
                expert_available: true,
            };
            let d = gate.decide(Some(&model), &input);
            assert!(
                d.same_bits(&fb.decision),
                "tau {tau} step {k}: {d:?} vs {:?}",
                fb.decision
            );
            novice_acts += (d.actor == bagger::core::gate::Actor::Novice) as usize;
        }
        if tau == 0.4 {
            assert!(
                novice_acts > 0,
                "the comparison should cover novice decisions too"
            );
        }
    }
}
