//! Error predictors: uncertainty grows away from the data, the UCB covers held-out errors at
//! about the normal rate, the sparse GP with every point inducing equals the exact GP, and
//! MC-dropout estimates are reproducible from their key.

use bagger::core::predictor::{
    Calibration, Ensemble, EnsembleConfig, ErrorPredictor, ExactGp, GpConfig, InducingInit,
    McDropout, McDropoutConfig, RbfHyper, SparseGp,
};
use bagger::core::rng;
use nalgebra::DMatrix;

/// y = 0.3 + 0.2 sin(2 x_0) + 0.1 x_1 (if d > 1) + N(0, noise^2); x ~ U(-1, 1)^d.
fn data(d: usize, n: usize, noise: f64, seed: u64) -> (DMatrix<f64>, Vec<f64>) {
    let mut r = rng::rng_from_key(seed);
    let x = DMatrix::from_fn(d, n, |_, _| rng::uniform(&mut r) * 2.0 - 1.0);
    let y = (0..n)
        .map(|j| {
            let c = x.column(j);
            0.3 + 0.2 * (2.0 * c[0]).sin()
                + if d > 1 { 0.1 * c[1] } else { 0.0 }
                + noise * rng::normal(&mut r)
        })
        .collect();
    (x, y)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

/// Median sigma at held-out points inside the data, and at points at distance `far` outside.
fn near_far(p: &dyn ErrorPredictor, d: usize, far: f64) -> (f64, f64) {
    let (xt, _) = data(d, 100, 0.0, 99);
    let near: Vec<f64> = (0..100)
        .map(|j| p.predict(xt.column(j).as_slice(), j as u64).sigma)
        .collect();
    let mut r = rng::rng_from_key(5);
    let farv: Vec<f64> = (0..50)
        .map(|j| {
            let mut v: Vec<f64> = (0..d).map(|_| rng::normal(&mut r)).collect();
            let norm = v.iter().map(|a| a * a).sum::<f64>().sqrt();
            v.iter_mut().for_each(|a| *a *= far / norm);
            p.predict(&v, 1000 + j).sigma
        })
        .collect();
    (median(near), median(farv))
}

/// Fractions of held-out points with y <= mu + 2 sigma, and with |y - mu| <= 2 sigma.
fn coverage(p: &dyn ErrorPredictor, d: usize, noise: f64) -> (f64, f64) {
    let (xt, yt) = data(d, 1000, noise, 1234);
    let (mut one, mut two) = (0, 0);
    for (j, y) in yt.iter().enumerate() {
        let e = p.predict(xt.column(j).as_slice(), j as u64);
        one += usize::from(*y <= e.ucb(2.0));
        two += usize::from((y - e.mu).abs() <= 2.0 * e.sigma);
    }
    (one as f64 / 1000.0, two as f64 / 1000.0)
}

fn quick_mc() -> McDropoutConfig {
    // homoscedastic noise in these data: the constant-noise calibration fits them
    let mut c = McDropoutConfig {
        hidden: vec![32, 32],
        calibration: Calibration::Noise,
        ..McDropoutConfig::default()
    };
    c.train.epochs = 150;
    c.train.patience = 20;
    c
}

fn quick_gp() -> GpConfig {
    GpConfig {
        restarts: 1,
        ..GpConfig::default()
    }
}

#[test]
fn mc_dropout_sigma_grows_away_from_data_and_ucb_covers() {
    for d in [1usize, 5] {
        let (x, y) = data(d, 600, 0.05, 1 + d as u64);
        let p = McDropout::fit(&quick_mc(), &x, &y, 3).unwrap();
        let (near, far) = near_far(&p, d, 6.0);
        assert!(far > 2.5 * near, "d={d}: sigma near {near}, far {far}");
        let (one, two) = coverage(&p, d, 0.05);
        assert!(
            (0.93..=1.0).contains(&one),
            "d={d}: one-sided coverage {one} (normal: 0.977)"
        );
        assert!(
            (0.89..=0.995).contains(&two),
            "d={d}: two-sided coverage {two} (normal: 0.954)"
        );
    }
}

#[test]
fn mc_dropout_is_reproducible_from_its_key() {
    let (x, y) = data(3, 200, 0.05, 8);
    let mut c = quick_mc();
    c.train.epochs = 20;
    let p = McDropout::fit(&c, &x, &y, 1).unwrap();
    let q = McDropout::fit(&c, &x, &y, 1).unwrap();
    assert_eq!(p, q, "same data and seed give identical weights");
    let s = [0.1, -0.2, 0.3];
    let a = p.predict(&s, 42);
    assert_eq!(a.mu.to_bits(), p.predict(&s, 42).mu.to_bits());
    assert_eq!(a.sigma.to_bits(), q.predict(&s, 42).sigma.to_bits());
    let b = p.predict(&s, 43);
    assert_ne!(
        a.mu.to_bits(),
        b.mu.to_bits(),
        "a different key draws different masks"
    );
    // the M passes really differ (dropout is on at prediction)
    let mut out = vec![0.0; p.samples()];
    p.sample_outputs(&s, 42, &mut out);
    let distinct = out
        .iter()
        .map(|v| v.to_bits())
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    assert!(
        distinct > p.samples() / 2,
        "{distinct} distinct outputs of {}",
        p.samples()
    );
    assert!(
        p.predict(&[1.0], 0).mu.is_nan(),
        "wrong-length state gives NaN"
    );
}

#[test]
fn gp_sigma_grows_away_from_data_and_ucb_covers() {
    for d in [1usize, 5] {
        let (x, y) = data(d, 250, 0.05, 11 + d as u64);
        let p = ExactGp::fit(&quick_gp(), &x, &y, 3).unwrap();
        let (near, far) = near_far(&p, d, 6.0);
        assert!(
            far > 2.5 * near,
            "d={d}: sigma near {near}, far {far}, hyper {:?}",
            p.hyper()
        );
        let (one, two) = coverage(&p, d, 0.05);
        assert!(
            (0.94..=1.0).contains(&one),
            "d={d}: one-sided coverage {one}"
        );
        assert!(
            (0.91..=0.99).contains(&two),
            "d={d}: two-sided coverage {two}"
        );
        // the fitted noise is near the true one (0.05^2 in target units)
        let noise_std = p.hyper().noise.sqrt() * std_of(&y);
        assert!(
            (0.035..0.07).contains(&noise_std),
            "d={d}: noise std {noise_std}"
        );
    }
}

fn std_of(y: &[f64]) -> f64 {
    let m = y.iter().sum::<f64>() / y.len() as f64;
    (y.iter().map(|v| (v - m).powi(2)).sum::<f64>() / y.len() as f64).sqrt()
}

#[test]
fn sparse_gp_with_all_points_inducing_equals_exact() {
    let (x, y) = data(3, 150, 0.05, 21);
    let cfg = GpConfig {
        restarts: 1,
        inducing: 1000,
        hyper_subset: 1000,
        ..GpConfig::default()
    };
    let exact = ExactGp::fit(&cfg, &x, &y, 7).unwrap();
    let sparse = SparseGp::fit(&cfg, &x, &y, 7).unwrap();
    assert_eq!(sparse.num_inducing(), 150);
    assert_eq!(exact.hyper(), sparse.hyper(), "same hyperparameter search");
    let (xt, _) = data(3, 200, 0.0, 22);
    let mut worst: f64 = 0.0;
    for j in 0..200 {
        let s = xt.column(j);
        let (a, b) = (
            exact.predict(s.as_slice(), 0),
            sparse.predict(s.as_slice(), 0),
        );
        worst = worst.max((a.mu - b.mu).abs() / a.mu.abs().max(1e-3));
        worst = worst.max((a.sigma - b.sigma).abs() / a.sigma);
    }
    assert!(worst < 1e-6, "worst relative difference {worst}");
    // and with fewer inducing points it is an approximation, not the same thing
    let cfg_small = GpConfig {
        inducing: 20,
        ..cfg
    };
    let small = SparseGp::fit(&cfg_small, &x, &y, 7).unwrap();
    let s = xt.column(0);
    let (a, b) = (
        exact.predict(s.as_slice(), 0),
        small.predict(s.as_slice(), 0),
    );
    assert!((a.mu - b.mu).abs() > 1e-9 || (a.sigma - b.sigma).abs() > 1e-9);
}

#[test]
fn sparse_gp_on_more_data_than_inducing_points_covers() {
    let (x, y) = data(2, 3000, 0.05, 31);
    let cfg = GpConfig {
        restarts: 0,
        inducing: 100,
        hyper_subset: 300,
        ..GpConfig::default()
    };
    let p = SparseGp::fit(&cfg, &x, &y, 1).unwrap();
    let (one, two) = coverage(&p, 2, 0.05);
    assert!((0.94..=1.0).contains(&one), "one-sided coverage {one}");
    assert!((0.91..=0.99).contains(&two), "two-sided coverage {two}");
    let (near, far) = near_far(&p, 2, 6.0);
    assert!(far > 2.5 * near, "sigma near {near}, far {far}");
}

/// Nearly coincident inducing points and the smallest noise the search allows make
/// B = I + Luu^-1 Kuf Kfu Luu^-T / s2 indefinite in floating point at the initial jitter (a
/// retrain on 8000 Hopper-sized states failed so); the fit must raise the jitter and go on.
#[test]
fn sparse_gp_with_near_duplicate_inducing_points_and_tiny_noise_fits() {
    let (x, y) = data(3, 4000, 0.0, 41);
    let mut z = x.columns(0, 100).into_owned();
    let mut twin = z.clone();
    twin.iter_mut().for_each(|v| *v += 1e-9);
    z = DMatrix::from_fn(3, 200, |i, j| {
        if j < 100 {
            z[(i, j)]
        } else {
            twin[(i, j - 100)]
        }
    });
    let hyper = RbfHyper {
        length_scales: vec![3.0; 3],
        amplitude: 1.0,
        noise: 1e-5,
    };
    let cfg = GpConfig::default();
    let p = SparseGp::fit_fixed(&cfg, &x, &y, &z, hyper).expect("fits with a larger jitter");
    for j in [0, 17, 999, 3999] {
        let s: Vec<f64> = x.column(j).iter().copied().collect();
        let e = p.predict(&s, 0);
        assert!(e.is_finite(), "{e:?}");
        assert!((e.mu - y[j]).abs() < 0.05, "mu {} vs y {}", e.mu, y[j]);
    }
}

#[test]
fn ensemble_sigma_grows_away_from_data() {
    let (x, y) = data(2, 400, 0.05, 41);
    let mut c = EnsembleConfig {
        members: 4,
        calibration: Calibration::Noise,
        ..EnsembleConfig::default()
    };
    c.train.epochs = 80;
    let p = Ensemble::fit(&c, &x, &y, 2).unwrap();
    let (near, far) = near_far(&p, 2, 6.0);
    assert!(far > 2.5 * near, "sigma near {near}, far {far}");
    let (one, _) = coverage(&p, 2, 0.05);
    assert!(one > 0.9, "one-sided coverage {one}");
}

/// The allocation-free MC-dropout hot path (f32) equals the generic training-time forward pass
/// of the network (f64 nalgebra products) with the same dropout masks to f32 precision, for
/// several shapes and keys, and its masks keep units at the configured rate.
#[test]
fn mc_dropout_fast_path_equals_generic_forward_with_same_masks() {
    let (x, y) = data(5, 300, 0.05, 21);
    for (hidden, samples) in [(vec![16, 16], 32), (vec![7, 5, 9], 13), (vec![12], 3)] {
        let c = McDropoutConfig {
            hidden: hidden.clone(),
            samples,
            calibration: Calibration::None,
            ..McDropoutConfig::default()
        };
        let mut c = c;
        c.train.epochs = 5;
        let p = McDropout::fit(&c, &x, &y, 4).unwrap();
        let (ym, ys) = (p.net().y_norm().mean[0], p.net().y_norm().scale[0]);
        let (mut kept, mut total) = (0usize, 0usize);
        for key in [0u64, 1, 0xDEAD_BEEF, u64::MAX] {
            let s: Vec<f64> = x.column(key as usize % 300).iter().copied().collect();
            let masks = p.masks(key);
            assert_eq!(masks.len(), hidden.len());
            for m in &masks {
                kept += m.iter().filter(|v| **v > 0.0).count();
                total += m.len();
            }
            let xs = DMatrix::from_fn(5, samples, |i, _| s[i]);
            let reference = p.net().forward_masked(&xs, &masks).unwrap();
            let mut fast = vec![0.0; samples];
            p.sample_outputs(&s, key, &mut fast);
            for (k, f) in fast.iter().enumerate() {
                // the hot path runs in f32 (fused multiply-adds), the reference in f64
                let r = reference[(0, k)] * ys + ym;
                assert!(
                    (f - r).abs() <= 1e-5 * r.abs().max(ys),
                    "{hidden:?} M={samples} key={key} pass {k}: fast {f} vs generic {r}"
                );
            }
            let e = p.predict(&s, key);
            let n = samples as f64;
            let mean = fast.iter().sum::<f64>() / n;
            let var = fast.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
            assert!((e.mu - mean).abs() <= 1e-12 * mean.abs().max(1.0));
            assert!((e.sigma - var.sqrt()).abs() <= 1e-9 * var.sqrt().max(1e-3));
        }
        let rate = kept as f64 / total as f64;
        assert!(
            (rate - 0.8).abs() < 0.06,
            "keep rate {rate} ({kept}/{total})"
        );
    }
}

/// The batched GP predictions (one cross covariance, blocked triangular solves) equal the
/// one-point path, for the exact and the sparse GP (k-means++ and random inducing points).
#[test]
fn gp_batch_predictions_equal_single_predictions() {
    let (x, y) = data(4, 400, 0.05, 51);
    let (xt, _) = data(4, 150, 0.0, 52);
    let cfg = GpConfig {
        restarts: 0,
        inducing: 60,
        hyper_subset: 200,
        ..GpConfig::default()
    };
    let exact = ExactGp::fit(&cfg, &x, &y, 3).unwrap();
    let km = SparseGp::fit(&cfg, &x, &y, 3).unwrap();
    let rnd = SparseGp::fit(
        &GpConfig {
            inducing_init: InducingInit::Random,
            ..cfg.clone()
        },
        &x,
        &y,
        3,
    )
    .unwrap();
    assert_eq!(km.num_inducing(), 60);
    for p in [&exact as &dyn ErrorPredictor, &km, &rnd] {
        let batch = p.predict_batch(&xt, 0);
        assert_eq!(batch.len(), 150);
        for (j, b) in batch.iter().enumerate() {
            let one = p.predict(xt.column(j).as_slice(), 0);
            assert!((one.mu - b.mu).abs() < 1e-9, "mu {} vs {}", one.mu, b.mu);
            assert!(
                (one.sigma - b.sigma).abs() < 1e-7 * one.sigma.max(1e-3),
                "sigma {} vs {}",
                one.sigma,
                b.sigma
            );
        }
    }
    // the two inducing choices are different approximations
    let a = km.predict(xt.column(0).as_slice(), 0);
    let b = rnd.predict(xt.column(0).as_slice(), 0);
    assert!((a.mu - b.mu).abs() > 1e-12 || (a.sigma - b.sigma).abs() > 1e-12);
}
