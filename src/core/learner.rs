//! Retraining between episodes: a pure function from (D, config, version, seed) to a new
//! versioned model.
//!
//! 1. The novice is trained on D.
//! 2. The error `epsilon(s) = ||novice(s) - expert(s)||_2` is computed on D with the new
//!    novice; with `oof_folds = K >= 2` each fold's errors come from a novice trained on the
//!    other folds (out-of-fold), so psi learns the error on states the novice was not fitted on.
//! 3. The error predictor psi (and, if configured, SafeDAgger's classifier) is trained on
//!    (s, epsilon).

use std::time::Instant;

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::dataset::Dataset;
use super::model::Model;
use super::policy::{ActionBounds, NovicePolicy, PolicyConfig, PolicyError};
use super::predictor::{Predictor, PredictorConfig, PredictorError};
use super::rng;
use super::safety::{SafetyClassifier, SafetyConfig};

/// Errors of a retrain.
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    #[error("data set has {got} samples, need at least {need}")]
    TooFewSamples { got: usize, need: usize },
    #[error("data set is {got_obs}x{got_act}, config expects actions of {want_act}")]
    Shape {
        got_obs: usize,
        got_act: usize,
        want_act: usize,
    },
    #[error("novice: {0}")]
    Novice(#[from] PolicyError),
    #[error("error predictor: {0}")]
    Predictor(#[from] PredictorError),
    #[error("safety classifier: {0}")]
    Safety(#[from] super::nn::NnError),
    #[error("novelty prior: {0}")]
    Novelty(#[from] super::novelty::NoveltyError),
}

/// Learner settings; defaults are the paper's Reacher settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LearnerConfig {
    pub novice: PolicyConfig,
    /// `None`: no error predictor (DAgger needs none).
    pub predictor: Option<PredictorConfig>,
    /// Train SafeDAgger's classifier.
    pub safety: Option<SafetyConfig>,
    /// K-fold out-of-fold errors for psi (0 or 1: in-sample errors).
    pub oof_folds: usize,
    /// Action bounds (`None` per side: unbounded). Length must match the action dimension.
    pub action_low: Option<Vec<f64>>,
    pub action_high: Option<Vec<f64>>,
    pub min_samples: usize,
    /// The novelty prior on psi's sigma (off by default: the paper's gate).
    pub novelty: super::novelty::NoveltyConfig,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        LearnerConfig {
            novice: PolicyConfig::reacher(),
            predictor: Some(PredictorConfig::default()),
            safety: None,
            oof_folds: 0,
            action_low: None,
            action_high: None,
            min_samples: 10,
            novelty: super::novelty::NoveltyConfig::default(),
        }
    }
}

/// What a retrain did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    pub version: u64,
    pub samples: usize,
    pub novice_epochs: usize,
    pub novice_val_loss: f64,
    /// Mean and max of the errors psi was trained on.
    pub error_mean: f64,
    pub error_max: f64,
    pub predictor: Option<String>,
    pub seconds: f64,
}

/// Runs retrains.
#[derive(Debug, Clone, PartialEq)]
pub struct Learner {
    config: LearnerConfig,
}

impl Learner {
    pub fn new(config: LearnerConfig) -> Self {
        Learner { config }
    }

    pub fn config(&self) -> &LearnerConfig {
        &self.config
    }

    fn bounds(&self, act_dim: usize) -> Result<ActionBounds, LearnError> {
        let low = self
            .config
            .action_low
            .clone()
            .unwrap_or_else(|| vec![f64::NEG_INFINITY; act_dim]);
        let high = self
            .config
            .action_high
            .clone()
            .unwrap_or_else(|| vec![f64::INFINITY; act_dim]);
        if low.len() != act_dim || high.len() != act_dim {
            return Err(LearnError::Shape {
                got_obs: 0,
                got_act: act_dim,
                want_act: low.len(),
            });
        }
        Ok(ActionBounds::new(low, high)?)
    }

    /// Trains a new model from `data`. Deterministic in (data, config, version, seed).
    pub fn train(
        &self,
        data: &Dataset,
        version: u64,
        seed: u64,
    ) -> Result<(Model, TrainReport), LearnError> {
        let t0 = Instant::now();
        let n = data.len();
        let need = self.config.min_samples.max(2);
        if n < need {
            return Err(LearnError::TooFewSamples { got: n, need });
        }
        let bounds = self.bounds(data.act_dim())?;
        let x = data.states_matrix();
        let y = data.actions_matrix();
        let s_nov = rng::derive(seed, version.wrapping_mul(0x100).wrapping_add(1));
        let (novice, rep) =
            NovicePolicy::fit_matrices(&x, &y, &self.config.novice, bounds.clone(), s_nov)?;
        let errors = if self.config.oof_folds >= 2 && self.config.predictor.is_some() {
            self.oof_errors(&x, &y, &bounds, s_nov)?
        } else {
            errors_of(&novice, &x, &y)
        };
        let predictor = match &self.config.predictor {
            Some(pc) => Some(Predictor::fit(
                pc,
                &x,
                &errors,
                rng::derive(seed, version.wrapping_mul(0x100).wrapping_add(2)),
            )?),
            None => None,
        };
        let safety = match &self.config.safety {
            Some(sc) => Some(SafetyClassifier::fit(
                sc,
                &x,
                &errors,
                rng::derive(seed, version.wrapping_mul(0x100).wrapping_add(3)),
            )?),
            None => None,
        };
        let novelty = match &predictor {
            Some(_) => super::novelty::NoveltyPrior::fit(data, &self.config.novelty)?,
            None => None,
        };
        let report = TrainReport {
            version,
            samples: n,
            novice_epochs: rep.epochs_run,
            novice_val_loss: rep.val_loss,
            error_mean: errors.iter().sum::<f64>() / n as f64,
            error_max: errors.iter().copied().fold(0.0, f64::max),
            predictor: predictor.as_ref().map(|p| p.kind().to_string()),
            seconds: t0.elapsed().as_secs_f64(),
        };
        Ok((
            Model {
                version,
                novice,
                predictor,
                safety,
                novelty,
            },
            report,
        ))
    }

    fn oof_errors(
        &self,
        x: &DMatrix<f64>,
        y: &DMatrix<f64>,
        bounds: &ActionBounds,
        seed: u64,
    ) -> Result<Vec<f64>, LearnError> {
        let n = x.ncols();
        let k = self.config.oof_folds.min(n);
        let mut order: Vec<usize> = (0..n).collect();
        let mut r = rng::rng_from_key(rng::derive(seed, 0xF01D));
        rng::shuffle(&mut r, &mut order);
        let mut errors = vec![0.0; n];
        for f in 0..k {
            let test: Vec<usize> = order
                .iter()
                .enumerate()
                .filter(|(i, _)| i % k == f)
                .map(|(_, &j)| j)
                .collect();
            let train: Vec<usize> = order
                .iter()
                .enumerate()
                .filter(|(i, _)| i % k != f)
                .map(|(_, &j)| j)
                .collect();
            let (p, _) = NovicePolicy::fit_matrices(
                &x.select_columns(train.iter()),
                &y.select_columns(train.iter()),
                &self.config.novice,
                bounds.clone(),
                rng::derive(seed, f as u64),
            )?;
            let xt = x.select_columns(test.iter());
            let yt = y.select_columns(test.iter());
            for (e, &j) in errors_of(&p, &xt, &yt).into_iter().zip(&test) {
                errors[j] = e;
            }
        }
        Ok(errors)
    }
}

/// `||novice(s) - a||_2` for every column.
pub fn errors_of(novice: &NovicePolicy, x: &DMatrix<f64>, y: &DMatrix<f64>) -> Vec<f64> {
    let pred = novice.act_batch(x);
    (0..x.ncols())
        .map(|j| (pred.column(j) - y.column(j)).norm())
        .collect()
}
