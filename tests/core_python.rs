//! A model file written by the library loads in Python with safetensors + numpy, and numpy
//! recomputes the same novice actions and psi outputs. Needs the project venv (`.venv`, or
//! `$BAGGER_PYTHON`) with numpy and safetensors; without it the test says so and passes,
//! except under CI (`CI=true`), where it fails.

use std::path::PathBuf;
use std::process::Command;

use bagger::core::learner::{Learner, LearnerConfig};
use bagger::core::nn::TrainConfig;
use bagger::core::policy::PolicyConfig;
use bagger::core::predictor::Predictor;
use bagger::core::{rng, Dataset};

mod python_support;

fn python() -> Option<PathBuf> {
    python_support::venv_python("numpy, safetensors", "core_python")
}

#[test]
fn model_file_loads_in_python_with_safetensors_and_numpy() {
    let Some(py) = python() else {
        return;
    };
    let mut d = Dataset::new(3, 2);
    let mut r = rng::rng_from_key(1);
    for _ in 0..200 {
        let s = [
            rng::normal(&mut r),
            rng::normal(&mut r),
            rng::normal(&mut r),
        ];
        d.push(&s, &[s[0].sin(), s[1] * s[2]]).unwrap();
    }
    let cfg = LearnerConfig {
        novice: PolicyConfig {
            hidden: vec![8, 8],
            train: TrainConfig {
                epochs: 20,
                ..TrainConfig::default()
            },
        },
        action_low: Some(vec![-0.5, -1.0]),
        action_high: Some(vec![0.5, 1.0]),
        ..LearnerConfig::default()
    };
    let (m, _) = Learner::new(cfg).train(&d, 7, 3).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.safetensors");
    m.save(&path).unwrap();
    let Some(Predictor::McDropout(psi)) = &m.predictor else {
        panic!("expected MC dropout")
    };
    let states: Vec<Vec<f64>> = (0..20).map(|i| d.state(i).to_vec()).collect();
    let actions: Vec<Vec<f64>> = states.iter().map(|s| m.novice.act(s)).collect();
    let psi_det: Vec<Vec<f64>> = states.iter().map(|s| psi.net().forward(s)).collect();
    let expected = serde_json::json!({ "version": 7, "states": states, "actions": actions, "psi_deterministic": psi_det });
    let exp_path = dir.path().join("expected.json");
    std::fs::write(&exp_path, expected.to_string()).unwrap();
    let script =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/python/check_core_model_load.py");
    let out = Command::new(py)
        .arg(script)
        .arg(&path)
        .arg(&exp_path)
        .output()
        .unwrap();
    eprintln!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "python could not load the model file");
}
