//! Split-conformal calibration reaches its target miss rate on held-out data whose residuals are
//! far from normal, where the Gaussian k misses it.

use bagger::core::calibrate::{conformal_k, exceedance_rate};
use bagger::replay::sweep::{row, StepEval};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

fn normal(rng: &mut Pcg64) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// (epsilon, mu, sigma): the predictor's mu is biased high for most states and the error has a
/// heavy right tail (10 % of states: exponential with mean 4 sigma), skewed and bimodal.
fn draw(rng: &mut Pcg64, n: usize) -> Vec<(f64, f64, f64)> {
    (0..n)
        .map(|_| {
            let mu = 0.05 + 0.25 * rng.random::<f64>();
            let sigma = 0.01 + 0.09 * rng.random::<f64>();
            let r = if rng.random::<f64>() < 0.9 {
                -0.6 + 0.3 * normal(rng)
            } else {
                -4.0 * (1.0 - rng.random::<f64>()).ln()
            };
            let eps = (mu + sigma * r).max(0.0);
            (eps, mu, sigma)
        })
        .collect()
}

/// Sample skewness of the residuals (0 for a normal distribution).
fn skewness(s: &[(f64, f64, f64)]) -> f64 {
    let r: Vec<f64> = s.iter().map(|(e, m, sg)| (e - m) / sg).collect();
    let n = r.len() as f64;
    let mean = r.iter().sum::<f64>() / n;
    let var = r.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    r.iter().map(|x| (x - mean).powi(3)).sum::<f64>() / n / var.powf(1.5)
}

#[test]
fn conformal_k_meets_target_on_non_normal_residuals() {
    let alpha = 0.05;
    let (n_cal, n_test, trials) = (4000usize, 20000usize, 20usize);
    let mut rates = Vec::new();
    let mut gauss_rates = Vec::new();
    for t in 0..trials {
        let mut rng = Pcg64::seed_from_u64(1000 + t as u64);
        let cal = draw(&mut rng, n_cal);
        let test = draw(&mut rng, n_test);
        if t == 0 {
            assert!(
                skewness(&cal) > 2.0,
                "residuals should be strongly skewed: {}",
                skewness(&cal)
            );
        }
        let c = conformal_k(cal.iter().copied(), alpha).unwrap();
        assert_eq!(c.n, n_cal);
        let rate = exceedance_rate(test.iter().copied(), c.k);
        // One trial: calibration (Beta) and test sampling error together, 4 standard errors.
        let se =
            (alpha * (1.0 - alpha) * (1.0 / (n_cal as f64 + 2.0) + 1.0 / n_test as f64)).sqrt();
        assert!(
            (rate - alpha).abs() < 4.0 * se,
            "trial {t}: rate {rate}, k {}",
            c.k
        );
        rates.push(rate);
        // The Gaussian one-sided 95 % multiplier, 1.645, does not hold here.
        gauss_rates.push(exceedance_rate(test.iter().copied(), 1.645));
    }
    let mean = rates.iter().sum::<f64>() / trials as f64;
    let se = (alpha * (1.0 - alpha) * (1.0 / (n_cal as f64 + 2.0) + 1.0 / n_test as f64)
        / trials as f64)
        .sqrt();
    assert!(
        (mean - alpha).abs() < 4.0 * se,
        "mean rate {mean} (se {se})"
    );
    let gauss = gauss_rates.iter().sum::<f64>() / trials as f64;
    // ... far beyond sampling error (about 20 standard errors with these sizes).
    assert!(
        gauss - alpha > 10.0 * se,
        "the Gaussian k should miss the target here: {gauss}"
    );
}

#[test]
fn calibrated_gate_bounds_the_miss_rate_at_every_tau() {
    let alpha = 0.02;
    let mut rng = Pcg64::seed_from_u64(7);
    let cal = draw(&mut rng, 5000);
    let test = draw(&mut rng, 50000);
    let k = conformal_k(cal.iter().copied(), alpha).unwrap().k;
    let evals: Vec<StepEval> = test
        .iter()
        .map(|&(e, m, s)| StepEval {
            mu: m,
            sigma: s,
            novice_ok: true,
            error: Some(e),
        })
        .collect();
    let se = (alpha * (1.0 - alpha) * (1.0 / 5002.0 + 1.0 / 50000.0)).sqrt();
    let mut worst_fixed: f64 = 0.0;
    for i in 0..=20 {
        let tau = 0.05 + 0.5 * i as f64 / 20.0;
        let r = row(&evals, tau, k);
        let miss = r.miss_rate.unwrap();
        assert!(
            miss <= alpha + 4.0 * se,
            "tau {tau}: miss {miss} with k {k}"
        );
        worst_fixed = worst_fixed.max(row(&evals, tau, 2.0).miss_rate.unwrap());
    }
    // With the paper's fixed k = 2 the miss rate goes past the target at some tau.
    assert!(
        worst_fixed > alpha + 4.0 * se,
        "fixed k=2 worst miss {worst_fixed}"
    );
}

#[test]
fn calibrate_a_trained_model_on_held_out_pairs() {
    use bagger::core::calibrate::calibrate_on_dataset;
    use bagger::core::dataset::Dataset;
    use bagger::core::learner::{Learner, LearnerConfig};
    let pair = |i: usize| {
        let s: Vec<f64> = (0..11)
            .map(|j| ((i * 11 + j) as f64 * 0.61).sin())
            .collect();
        let a = vec![
            (s[0] * s[1]).tanh() + 0.3 * s[2].powi(3),
            (s[3] - s[4]).tanh(),
        ];
        (s, a)
    };
    let mut train = Dataset::new(11, 2);
    let mut cal = Dataset::new(11, 2);
    let mut test = Dataset::new(11, 2);
    for i in 0..3000 {
        let (s, a) = pair(i);
        match i % 3 {
            0 => train.push(&s, &a).unwrap(),
            1 => cal.push(&s, &a).unwrap(),
            _ => test.push(&s, &a).unwrap(),
        }
    }
    let (model, _) = Learner::new(LearnerConfig::default())
        .train(&train, 1, 2)
        .unwrap();
    let alpha = 0.1;
    let c = calibrate_on_dataset(&model, &cal, alpha, 5).unwrap();
    assert_eq!(c.n, 1000);
    // On fresh pairs the exceedance rate is near alpha (1000 + 1000 samples: 4 se ~ 0.054).
    use bagger::core::predictor::ErrorPredictor;
    let pred = model.predictor.as_ref().unwrap();
    let samples = (0..test.len()).map(|i| {
        let a = model.novice.act(test.state(i));
        let e = test.action(i);
        let eps = ((a[0] - e[0]).powi(2) + (a[1] - e[1]).powi(2)).sqrt();
        let est = pred.predict(test.state(i), bagger::core::rng::derive(6, i as u64));
        (eps, est.mu, est.sigma)
    });
    let rate = exceedance_rate(samples, c.k);
    let se = (alpha * (1.0 - alpha) * (1.0 / 1002.0 + 1.0 / 1000.0)).sqrt();
    assert!((rate - alpha).abs() < 4.0 * se, "rate {rate}, k {}", c.k);
}
