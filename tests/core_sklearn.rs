//! The exact GP against scikit-learn's GaussianProcessRegressor (RBF + WhiteKernel,
//! normalize_y=True), live: benches/peers/gp_reference.py fits sklearn on data it makes, and
//! the same data go through `ExactGp`. Needs the project venv (`.venv`, or `$BAGGER_PYTHON`)
//! with numpy and scikit-learn; without it the test says so and passes,
//! except under CI (`CI=true`), where it fails.

use std::path::PathBuf;
use std::process::Command;

use bagger::core::predictor::{ErrorPredictor, ExactGp, GpConfig, RbfHyper};
use nalgebra::DMatrix;
use serde_json::Value;

mod python_support;

fn python() -> Option<PathBuf> {
    python_support::venv_python("numpy, sklearn", "core_sklearn")
}

fn matrix(v: &Value) -> DMatrix<f64> {
    // rows of the JSON are samples; our layout is one sample per column
    let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone()).unwrap();
    DMatrix::from_fn(rows[0].len(), rows.len(), |i, j| rows[j][i])
}

fn floats(v: &Value) -> Vec<f64> {
    serde_json::from_value(v.clone()).unwrap()
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-12)
}

fn compare(amplitude: bool, d: usize, n: usize, seed: u64) {
    let Some(py) = python() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ref.json");
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("benches/peers/gp_reference.py");
    let mut cmd = Command::new(py);
    cmd.arg(script)
        .args([
            "--n",
            &n.to_string(),
            "--d",
            &d.to_string(),
            "--seed",
            &seed.to_string(),
        ])
        .arg("--out")
        .arg(&out);
    if amplitude {
        cmd.arg("--amplitude");
    }
    let st = cmd.status().unwrap();
    assert!(st.success(), "reference script failed");
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let x = matrix(&r["x"]);
    let y = floats(&r["y"]);
    let xt = matrix(&r["x_test"]);
    let cfg = GpConfig {
        normalize_x: false,
        fit_amplitude: amplitude,
        restarts: 0,
        length_scale_init: 1.0,
        noise_init: 0.1,
        amplitude_init: 1.0,
        ..GpConfig::default()
    };

    // 1. fixed hyperparameters: the posterior algebra alone
    let f = &r["fixed"];
    let hyper = RbfHyper {
        length_scales: floats(&f["length_scales"]),
        noise: f["noise"].as_f64().unwrap(),
        amplitude: f["amplitude"].as_f64().unwrap(),
    };
    let gpf = ExactGp::fit_fixed(&cfg, &x, &y, hyper).unwrap();
    assert!(
        rel(gpf.log_marginal_likelihood(), f["lml"].as_f64().unwrap()) < 1e-9,
        "fixed lml"
    );
    let (fm, fs) = (floats(&f["mean"]), floats(&f["std"]));
    for j in 0..xt.ncols() {
        let e = gpf.predict(xt.column(j).as_slice(), 0);
        assert!(
            rel(e.mu, fm[j]) < 1e-8,
            "fixed mean {j}: {} vs {}",
            e.mu,
            fm[j]
        );
        assert!(
            rel(e.sigma, fs[j]) < 1e-8,
            "fixed std {j}: {} vs {}",
            e.sigma,
            fs[j]
        );
    }

    // 2. hyperparameters by maximising the log marginal likelihood, from the same start
    let gp = ExactGp::fit(&cfg, &x, &y, 0).unwrap();
    let sk_lml = r["lml"].as_f64().unwrap();
    eprintln!(
        "amplitude={amplitude}: ours lml {} ls {:?} noise {} amp {}; sklearn lml {sk_lml} ls {:?} noise {} amp {}",
        gp.log_marginal_likelihood(),
        gp.hyper().length_scales,
        gp.hyper().noise,
        gp.hyper().amplitude,
        r["length_scales"],
        r["noise"],
        r["amplitude"]
    );
    assert!(
        gp.log_marginal_likelihood() >= sk_lml - 1e-6 * sk_lml.abs(),
        "our optimum {} is worse than sklearn's {sk_lml}",
        gp.log_marginal_likelihood()
    );
    let (m, s) = (floats(&r["mean"]), floats(&r["std"]));
    let mut worst: f64 = 0.0;
    for j in 0..xt.ncols() {
        let e = gp.predict(xt.column(j).as_slice(), 0);
        worst = worst.max(rel(e.mu, m[j])).max(rel(e.sigma, s[j]));
    }
    assert!(worst < 1e-3, "worst relative difference to sklearn {worst}");
}

#[test]
fn exact_gp_matches_sklearn_rbf_white() {
    compare(false, 3, 200, 0);
}

#[test]
fn exact_gp_matches_sklearn_constant_rbf_white() {
    compare(true, 2, 150, 1);
}
