//! The gate's `k` (sigmas in `mu + k sigma <= tau`): fixed, or calibrated after every retrain.
//!
//! `k_mode: fixed` uses the `k` parameter (the paper's 2). `k_mode: calibrated` replaces it
//! after each retrain by the split-conformal `k` of [`crate::core::calibrate`] for a target
//! miss rate `alpha` (`target_miss_rate`), clamped at `k >= 0` (a negative `k` would let the
//! novice act with a bound *below* its predicted error).
//!
//! What is held out, exactly: D (the queries) is split once per sample, by its index, into a
//! fitting part and a calibration part (a fraction `calibration_fraction` of the samples, chosen
//! by a hash of the seed and the index, so a sample stays on its side as D grows). In
//! calibrated mode the learner trains the novice *and* the error predictor on the fitting part
//! only; `k` comes from the residuals `(epsilon - mu) / sigma` of the model that is deployed on
//! the calibration part, which that model never saw. This is plain split conformal: no fold
//! models, no approximation, at the price of training on `1 - calibration_fraction` of D.
//!
//! What the guarantee covers, honestly: the bound `P(epsilon <= mu + k sigma) >= 1 - alpha`
//! holds for a new state exchangeable with the calibration states, and those are *queried*
//! states (the ones the expert was asked about: early episodes, and states where the novice was
//! uncertain). States where the novice is let through are, by construction, ones the model finds
//! easy, so the guarantee is not a proof about them; it is the same assumption `bagger replay
//! --target-miss-rate` makes, with a held-out set instead of the normal assumption behind a
//! fixed `k`. Until the calibration part has enough samples (`min_samples(alpha)`, 19 for
//! `alpha = 0.05`) the fixed `k` stays in use, and the reason is reported.

use crate::core::calibrate::{calibrate_on_dataset, CalibrateError, Calibration};
use crate::core::dataset::{DataError, Dataset};
use crate::core::learner::{LearnError, Learner};
use crate::core::model::Model;
use crate::core::rng;

/// How the gate's `k` is chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum KMode {
    /// The `k` parameter.
    Fixed,
    /// Split-conformal `k` for a target miss rate, from a held-out part of D.
    Calibrated {
        target_miss_rate: f64,
        calibration_fraction: f64,
    },
}

/// Why the `k_mode` parameters do not make a [`KMode`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KModeParamError {
    #[error("k_mode {0:?}: fixed|calibrated")]
    UnknownMode(String),
    #[error("target_miss_rate must be in (0, 1), got {0}")]
    TargetMissRate(f64),
    #[error("calibration_fraction must be in (0, 1), got {0}")]
    CalibrationFraction(f64),
}

impl KMode {
    /// From the `k_mode`, `target_miss_rate` and `calibration_fraction` parameters.
    pub fn parse(
        mode: &str,
        target_miss_rate: f64,
        fraction: f64,
    ) -> Result<KMode, KModeParamError> {
        match mode {
            "fixed" => Ok(KMode::Fixed),
            "calibrated" => {
                if !(target_miss_rate > 0.0 && target_miss_rate < 1.0) {
                    return Err(KModeParamError::TargetMissRate(target_miss_rate));
                }
                if !(fraction > 0.0 && fraction < 1.0) {
                    return Err(KModeParamError::CalibrationFraction(fraction));
                }
                Ok(KMode::Calibrated {
                    target_miss_rate,
                    calibration_fraction: fraction,
                })
            }
            other => Err(KModeParamError::UnknownMode(other.to_owned())),
        }
    }

    pub fn as_str(&self) -> &'static str {
        match self {
            KMode::Fixed => "fixed",
            KMode::Calibrated { .. } => "calibrated",
        }
    }
}

/// Errors of a retrain with calibration.
#[derive(Debug, thiserror::Error)]
pub enum KModeError {
    #[error(transparent)]
    Learn(#[from] LearnError),
    #[error(transparent)]
    Data(#[from] DataError),
}

/// Whether sample `i` of D belongs to the calibration part.
pub fn is_calibration_sample(seed: u64, i: usize, fraction: f64) -> bool {
    // A stable pseudo-random number in [0, 1) per (seed, i).
    let h = rng::derive(seed ^ 0xca1b_0a7e_d00d_f00d, i as u64);
    ((h >> 11) as f64 / (1u64 << 53) as f64) < fraction
}

/// Splits D into (fitting part, calibration part); see the module docs.
pub fn split(data: &Dataset, seed: u64, fraction: f64) -> Result<(Dataset, Dataset), DataError> {
    let mut fit = Dataset::new(data.obs_dim(), data.act_dim());
    let mut cal = Dataset::new(data.obs_dim(), data.act_dim());
    for i in 0..data.len() {
        let target = if is_calibration_sample(seed, i, fraction) {
            &mut cal
        } else {
            &mut fit
        };
        target.push(data.state(i), data.action(i))?;
    }
    Ok((fit, cal))
}

/// The `k` a retrain leaves in force.
#[derive(Debug, Clone, PartialEq)]
pub enum KChoice {
    /// Fixed mode: the parameter.
    Fixed,
    /// Calibrated; `k` is `max(0, calibration.k)`.
    Calibrated { k: f64, calibration: Calibration },
    /// Calibrated mode, but no `k` could be computed (too few held-out samples, no predictor):
    /// the fixed `k` stays.
    NotCalibrated {
        why: CalibrateError,
        held_out: usize,
    },
}

impl KChoice {
    /// The `k` to gate with, given the fixed one.
    pub fn k(&self, fixed: f64) -> f64 {
        match self {
            KChoice::Calibrated { k, .. } => *k,
            _ => fixed,
        }
    }
}

/// A retrain in the given mode: in fixed mode the learner fits all of D; in calibrated mode it
/// fits the fitting part and `k` is calibrated on the rest. `seed` is this retrain's training
/// seed; `run_seed` (the run's) decides the split, so the split is the same at every retrain.
/// Deterministic in its inputs.
pub fn train(
    learner: &Learner,
    data: &Dataset,
    version: u64,
    seed: u64,
    run_seed: u64,
    mode: KMode,
) -> Result<(Model, KChoice), KModeError> {
    match mode {
        KMode::Fixed => {
            let (m, _) = learner.train(data, version, seed)?;
            Ok((m, KChoice::Fixed))
        }
        KMode::Calibrated {
            target_miss_rate,
            calibration_fraction,
        } => {
            let (fit, cal) = split(data, run_seed, calibration_fraction)?;
            let (m, _) = learner.train(&fit, version, seed)?;
            let choice = match calibrate_on_dataset(&m, &cal, target_miss_rate, seed) {
                Ok(c) => KChoice::Calibrated {
                    k: c.k.max(0.0),
                    calibration: c,
                },
                Err(why) => KChoice::NotCalibrated {
                    why,
                    held_out: cal.len(),
                },
            };
            Ok((m, choice))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::learner::LearnerConfig;

    fn data(n: usize) -> Dataset {
        let mut d = Dataset::new(3, 2);
        for i in 0..n {
            let t = i as f64 * 0.37;
            let s = [t.sin(), (1.3 * t).cos(), (0.7 * t).sin()];
            let a = [(s[0] + 0.5 * s[1]).tanh(), (s[2] - s[0]).tanh()];
            d.push(&s, &a).unwrap();
        }
        d
    }

    #[test]
    fn parse_checks_its_parameters() {
        assert_eq!(KMode::parse("fixed", 7.0, 7.0), Ok(KMode::Fixed));
        assert!(KMode::parse("calibrated", 0.05, 0.2).is_ok());
        assert_eq!(
            KMode::parse("calibrated", 0.0, 0.2),
            Err(KModeParamError::TargetMissRate(0.0))
        );
        assert_eq!(
            KMode::parse("calibrated", 0.05, 1.0),
            Err(KModeParamError::CalibrationFraction(1.0))
        );
        assert_eq!(
            KMode::parse("conformal", 0.05, 0.2),
            Err(KModeParamError::UnknownMode("conformal".into()))
        );
    }

    #[test]
    fn split_is_stable_as_d_grows_and_disjoint() {
        let small = data(60);
        let big = data(200);
        let (f1, c1) = split(&small, 3, 0.2).unwrap();
        let (f2, c2) = split(&big, 3, 0.2).unwrap();
        assert_eq!(f1.len() + c1.len(), 60);
        assert_eq!(f2.len() + c2.len(), 200);
        // The first 60 samples fall on the same sides in both.
        for i in 0..c1.len() {
            assert_eq!(c1.state(i), c2.state(i));
        }
        for i in 0..f1.len() {
            assert_eq!(f1.state(i), f2.state(i));
        }
        // Roughly the fraction asked for.
        let frac = c2.len() as f64 / 200.0;
        assert!((0.1..0.3).contains(&frac), "{frac}");
    }

    #[test]
    fn calibrated_model_never_saw_the_calibration_part_and_k_is_the_conformal_one() {
        let d = data(240);
        let learner = Learner::new(LearnerConfig {
            min_samples: 2,
            ..LearnerConfig::default()
        });
        let mode = KMode::parse("calibrated", 0.1, 0.25).unwrap();
        let (m, choice) = train(&learner, &d, 1, 5, 5, mode).unwrap();
        let (fit, cal) = split(&d, 5, 0.25).unwrap();
        // The deployed model is the one trained on the fitting part alone.
        let (m_fit, _) = learner.train(&fit, 1, 5).unwrap();
        for i in 0..d.len() {
            assert_eq!(
                m.novice.act(d.state(i)),
                m_fit.novice.act(d.state(i)),
                "sample {i}"
            );
        }
        // k is the conformal quantile on the held-out part, clamped at 0.
        let want = calibrate_on_dataset(&m_fit, &cal, 0.1, 5).unwrap();
        match choice {
            KChoice::Calibrated { k, calibration } => {
                assert_eq!(calibration, want);
                assert_eq!(k, want.k.max(0.0));
                assert!(k >= 0.0);
                assert_eq!(calibration.n + calibration.skipped, cal.len());
                // The bound holds on the calibration part at the rate asked for.
                assert!(rate_at(&m, &cal, k) <= 0.1 + 1e-12);
            }
            other => panic!("not calibrated: {other:?}"),
        }
    }

    #[test]
    fn too_few_held_out_keeps_the_fixed_k() {
        let d = data(40);
        let learner = Learner::new(LearnerConfig {
            min_samples: 2,
            ..LearnerConfig::default()
        });
        let mode = KMode::parse("calibrated", 0.01, 0.2).unwrap();
        let (_, choice) = train(&learner, &d, 1, 5, 5, mode).unwrap();
        match &choice {
            KChoice::NotCalibrated { why, held_out } => {
                assert!(matches!(why, CalibrateError::TooFew { .. }), "{why}");
                assert!(*held_out < 99);
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(choice.k(2.0), 2.0);
        let (_, fixed) = train(&learner, &d, 1, 5, 5, KMode::Fixed).unwrap();
        assert_eq!(fixed, KChoice::Fixed);
    }

    fn rate_at(m: &Model, d: &Dataset, k: f64) -> f64 {
        use crate::core::predictor::ErrorPredictor;
        let p = m.predictor.as_ref().unwrap();
        let over = (0..d.len())
            .filter(|&i| {
                let a = m.novice.act(d.state(i));
                let eps = a
                    .iter()
                    .zip(d.action(i))
                    .map(|(x, y)| (x - y) * (x - y))
                    .sum::<f64>()
                    .sqrt();
                let e = p.predict(d.state(i), rng::derive(5, i as u64));
                eps > e.mu + k * e.sigma
            })
            .count();
        over as f64 / d.len() as f64
    }
}
