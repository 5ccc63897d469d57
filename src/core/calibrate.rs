//! Split-conformal calibration of the gate's `k` in `mu + k sigma <= tau`.
//!
//! The BAgger gate lets the novice act when `ucb = mu + k sigma <= tau`. With the paper's fixed
//! `k = 2` the chance that the true error `epsilon` exceeds the bound is about 2.3 % only if
//! `epsilon` is Gaussian around `mu` with spread `sigma`, which it is not (it is a norm: skewed,
//! bounded below by 0, often heavy-tailed).
//!
//! Split-conformal calibration drops that assumption. On held-out steps (not used to train the
//! predictor) compute the normalised residuals `r_i = (epsilon_i - mu_i) / sigma_i`, sort them,
//! and take
//!
//! ```text
//! k = r_(m),   m = ceil((n + 1) (1 - alpha))      (the m-th smallest of n residuals)
//! ```
//!
//! For a new step exchangeable with the held-out ones, `P(epsilon <= mu + k sigma) >= 1 - alpha`
//! (Vovk et al.; Lei et al. 2018), whatever the distribution of the residuals. Since the novice
//! acts only when `mu + k sigma <= tau`, a *miss* (novice let through although
//! `epsilon > tau`) implies `epsilon > mu + k sigma`, so the miss rate over all steps is at most
//! `alpha`, at every `tau`. The guarantee is marginal (over steps), and it is also tight: the
//! rate of `epsilon > mu + k sigma` is below `alpha + 1/(n + 1)` when residuals have no ties.
//!
//! [`conformal_k`] is the function the arbiter can call for a `k_mode: calibrated`: feed it the
//! `(epsilon, mu, sigma)` of samples the predictor was not trained on, and use the returned `k`
//! in place of the fixed one ([`calibrate_on_dataset`] does this for a model and a held-out
//! `Dataset`). It needs at least `ceil(1/alpha) - 1` residuals, else
//! [`CalibrateError::TooFew`].

/// Why calibration could not produce a `k`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrateError {
    #[error("target miss rate {0} is not in (0, 1)")]
    BadAlpha(f64),
    #[error(
        "{n} usable calibration residuals; a target miss rate of {alpha} needs at least {needed}"
    )]
    TooFew { n: usize, alpha: f64, needed: usize },
    #[error("the model has no error predictor to calibrate")]
    NoPredictor,
}

/// The result of a calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// The calibrated multiplier of sigma.
    pub k: f64,
    /// The target miss rate.
    pub alpha: f64,
    /// Residuals used.
    pub n: usize,
    /// Samples skipped because epsilon, mu or sigma was not finite or sigma was negative.
    pub skipped: usize,
    /// The 1-based rank of `k` among the sorted residuals.
    pub rank: usize,
}

/// The normalised residual `(epsilon - mu) / sigma`; `sigma = 0` gives +-infinity (or 0 when
/// `epsilon == mu`). `None` for non-finite inputs or negative sigma.
pub fn residual(epsilon: f64, mu: f64, sigma: f64) -> Option<f64> {
    if !(epsilon.is_finite() && mu.is_finite() && sigma.is_finite()) || sigma < 0.0 {
        return None;
    }
    let d = epsilon - mu;
    if sigma == 0.0 {
        return Some(if d > 0.0 {
            f64::INFINITY
        } else if d < 0.0 {
            f64::NEG_INFINITY
        } else {
            0.0
        });
    }
    Some(d / sigma)
}

/// The smallest number of residuals for which a target miss rate `alpha` gives a finite `k`.
pub fn min_samples(alpha: f64) -> usize {
    // need ceil((n + 1)(1 - alpha)) <= n  <=>  n >= (1 - alpha) / alpha
    (((1.0 - alpha) / alpha) - 1e-9).ceil().max(1.0) as usize
}

/// Split-conformal `k` from held-out `(epsilon, mu, sigma)` triples, for a miss rate of at most
/// `alpha` (see the module docs).
pub fn conformal_k<I>(samples: I, alpha: f64) -> Result<Calibration, CalibrateError>
where
    I: IntoIterator<Item = (f64, f64, f64)>,
{
    if !(alpha > 0.0 && alpha < 1.0) {
        return Err(CalibrateError::BadAlpha(alpha));
    }
    let mut skipped = 0usize;
    let mut r: Vec<f64> = Vec::new();
    for (e, m, s) in samples {
        match residual(e, m, s) {
            Some(x) => r.push(x),
            None => skipped += 1,
        }
    }
    let n = r.len();
    let rank = ((n as f64 + 1.0) * (1.0 - alpha) - 1e-9).ceil() as usize;
    if n == 0 || rank > n {
        return Err(CalibrateError::TooFew {
            n,
            alpha,
            needed: min_samples(alpha),
        });
    }
    let rank = rank.max(1);
    r.sort_by(f64::total_cmp);
    Ok(Calibration {
        k: r[rank - 1],
        alpha,
        n,
        skipped,
        rank,
    })
}

/// The fraction of `(epsilon, mu, sigma)` with `epsilon > mu + k sigma`: the miss rate bound's
/// left side, for checking a calibration on fresh data.
pub fn exceedance_rate<I>(samples: I, k: f64) -> f64
where
    I: IntoIterator<Item = (f64, f64, f64)>,
{
    let (mut n, mut over) = (0usize, 0usize);
    for (e, m, s) in samples {
        n += 1;
        if e > m + k * s {
            over += 1;
        }
    }
    if n == 0 {
        0.0
    } else {
        over as f64 / n as f64
    }
}

/// Calibrates `k` for `model` on held-out pairs `data` (states and expert actions the model was
/// not trained on): `epsilon = ||novice(s) - a||`, `(mu, sigma)` from the model's predictor with
/// key `rng::derive(seed, i)` for sample `i`. The arbiter's `k_mode: calibrated` can call this
/// after a retrain with a held-out slice of D.
pub fn calibrate_on_dataset(
    model: &crate::core::model::Model,
    data: &crate::core::dataset::Dataset,
    alpha: f64,
    seed: u64,
) -> Result<Calibration, CalibrateError> {
    use crate::core::predictor::ErrorPredictor;
    let Some(pred) = model.predictor.as_ref() else {
        return Err(CalibrateError::NoPredictor);
    };
    let samples = (0..data.len()).map(|i| {
        let s = data.state(i);
        let eps = match model.novice.try_act(s) {
            Ok(a) => a
                .iter()
                .zip(data.action(i))
                .map(|(x, y)| (x - y) * (x - y))
                .sum::<f64>()
                .sqrt(),
            Err(_) => f64::NAN,
        };
        let est = pred.predict(s, crate::core::rng::derive(seed, i as u64));
        (eps, est.mu, est.sigma)
    });
    conformal_k(samples, alpha)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rank_is_the_conformal_quantile() {
        // residuals 1..=19, alpha 0.1: m = ceil(20 * 0.9) = 18
        let s: Vec<(f64, f64, f64)> = (1..=19).map(|i| (i as f64, 0.0, 1.0)).collect();
        let c = conformal_k(s, 0.1).unwrap();
        assert_eq!(c.rank, 18);
        assert_eq!(c.k, 18.0);
        assert_eq!(c.n, 19);
    }

    #[test]
    fn too_few_and_bad_alpha() {
        let s: Vec<(f64, f64, f64)> = (0..5).map(|i| (i as f64, 0.0, 1.0)).collect();
        assert!(matches!(
            conformal_k(s.clone(), 0.05),
            Err(CalibrateError::TooFew {
                n: 5,
                needed: 19,
                ..
            })
        ));
        assert_eq!(
            conformal_k(s.clone(), 0.0),
            Err(CalibrateError::BadAlpha(0.0))
        );
        assert_eq!(conformal_k(s, 1.5), Err(CalibrateError::BadAlpha(1.5)));
        assert_eq!(min_samples(0.05), 19);
        assert_eq!(min_samples(0.1), 9);
    }

    #[test]
    fn non_finite_and_zero_sigma() {
        assert_eq!(residual(1.0, 0.5, 0.0), Some(f64::INFINITY));
        assert_eq!(residual(0.0, 0.5, 0.0), Some(f64::NEG_INFINITY));
        assert_eq!(residual(f64::NAN, 0.5, 1.0), None);
        assert_eq!(residual(1.0, 0.5, -1.0), None);
        let s = vec![(f64::NAN, 0.0, 1.0), (1.0, 0.0, 1.0), (2.0, 0.0, 1.0)];
        let c = conformal_k(s, 0.5).unwrap();
        assert_eq!(c.skipped, 1);
        assert_eq!(c.n, 2);
    }

    #[test]
    fn empty_input_is_too_few() {
        let e: Vec<(f64, f64, f64)> = Vec::new();
        assert!(matches!(
            conformal_k(e, 0.1),
            Err(CalibrateError::TooFew { n: 0, .. })
        ));
    }
}
