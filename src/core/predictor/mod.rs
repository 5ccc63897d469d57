//! Error predictors psi: fitted on (state, novice error) pairs, they predict the mean and the
//! standard deviation of the error at a state. The gate compares `mu + k sigma` with tau.
//!
//! - [`McDropout`]: an MLP with dropout kept on at prediction, M masks per decision evaluated as
//!   one batched product; masks drawn from the decision's key (reproducible).
//! - [`ExactGp`]: RBF (per-dimension length scales) + white noise, normalised targets,
//!   hyperparameters by maximising the log marginal likelihood (scikit-learn's
//!   GaussianProcessRegressor with RBF + WhiteKernel, normalize_y=True).
//! - [`SparseGp`]: the same kernel with m inducing points (variational / DTC predictive); with
//!   every training point as an inducing point it equals the exact GP.
//! - [`Ensemble`]: K networks on bootstrap samples; the spread across members is sigma.

mod ensemble;
mod gp;
mod mc_dropout;

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

pub use ensemble::{Ensemble, EnsembleConfig};
pub use gp::{ExactGp, GpConfig, InducingInit, RbfHyper, SparseGp};
pub use mc_dropout::{Calibration, Kernel as McKernel, McDropout, McDropoutConfig};

use super::nn::NnError;
use super::rng;
use super::tensors::{TensorError, TensorReader, TensorWriter};

/// Errors of fitting or loading a predictor.
#[derive(Debug, thiserror::Error)]
pub enum PredictorError {
    #[error("network: {0}")]
    Nn(#[from] NnError),
    #[error("model file: {0}")]
    Tensor(#[from] TensorError),
    #[error("invalid config: {0}")]
    Config(String),
    #[error("data: {0}")]
    Data(String),
    #[error("linear algebra: {0}")]
    Linalg(String),
}

/// Predicted error at a state: mean and standard deviation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorEstimate {
    pub mu: f64,
    pub sigma: f64,
}

impl ErrorEstimate {
    pub const NAN: ErrorEstimate = ErrorEstimate {
        mu: f64::NAN,
        sigma: f64::NAN,
    };

    /// Upper confidence bound `mu + k sigma`.
    #[inline]
    pub fn ucb(&self, k: f64) -> f64 {
        self.mu + k * self.sigma
    }

    pub fn is_finite(&self) -> bool {
        self.mu.is_finite() && self.sigma.is_finite()
    }
}

/// The contract every error predictor meets.
pub trait ErrorPredictor: Send + Sync {
    /// Dimension of the states it takes.
    fn input_dim(&self) -> usize;

    /// Mean and std of the error at `state`. `key` seeds any randomness (MC dropout masks), so
    /// the same key gives the same estimate. A state of the wrong length gives NaN.
    fn predict(&self, state: &[f64], key: u64) -> ErrorEstimate;

    /// Estimates for every column of `states` (`input_dim x n`); column j uses key
    /// `rng::derive(key, j)`.
    fn predict_batch(&self, states: &DMatrix<f64>, key: u64) -> Vec<ErrorEstimate> {
        states
            .column_iter()
            .enumerate()
            .map(|(j, c)| {
                let s: Vec<f64> = c.iter().copied().collect();
                self.predict(&s, rng::derive(key, j as u64))
            })
            .collect()
    }
}

/// Which predictor to fit, and how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PredictorConfig {
    McDropout(McDropoutConfig),
    /// Exact GP up to `exact_max` samples, sparse above.
    Gp(GpConfig),
    Ensemble(EnsembleConfig),
}

impl Default for PredictorConfig {
    fn default() -> Self {
        PredictorConfig::McDropout(McDropoutConfig::default())
    }
}

/// A fitted predictor of any kind (what a model holds and serialises).
#[derive(Debug, Clone, PartialEq)]
pub enum Predictor {
    McDropout(McDropout),
    ExactGp(ExactGp),
    SparseGp(SparseGp),
    Ensemble(Ensemble),
}

impl Predictor {
    /// Fits the configured predictor on states `x` (`dim x n`) and errors `y` (length n).
    pub fn fit(
        cfg: &PredictorConfig,
        x: &DMatrix<f64>,
        y: &[f64],
        seed: u64,
    ) -> Result<Self, PredictorError> {
        Ok(match cfg {
            PredictorConfig::McDropout(c) => Predictor::McDropout(McDropout::fit(c, x, y, seed)?),
            PredictorConfig::Ensemble(c) => Predictor::Ensemble(Ensemble::fit(c, x, y, seed)?),
            PredictorConfig::Gp(c) => {
                if x.ncols() <= c.exact_max {
                    Predictor::ExactGp(ExactGp::fit(c, x, y, seed)?)
                } else {
                    Predictor::SparseGp(SparseGp::fit(c, x, y, seed)?)
                }
            }
        })
    }

    /// Short name (`mc_dropout`, `exact_gp`, `sparse_gp`, `ensemble`).
    pub fn kind(&self) -> &'static str {
        match self {
            Predictor::McDropout(_) => "mc_dropout",
            Predictor::ExactGp(_) => "exact_gp",
            Predictor::SparseGp(_) => "sparse_gp",
            Predictor::Ensemble(_) => "ensemble",
        }
    }

    fn inner(&self) -> &dyn ErrorPredictor {
        match self {
            Predictor::McDropout(p) => p,
            Predictor::ExactGp(p) => p,
            Predictor::SparseGp(p) => p,
            Predictor::Ensemble(p) => p,
        }
    }

    /// Writes the tensors under `prefix`; returns the metadata JSON.
    pub(crate) fn write(
        &self,
        w: &mut TensorWriter,
        prefix: &str,
    ) -> Result<String, PredictorError> {
        let meta = match self {
            Predictor::McDropout(p) => p.write(w, prefix),
            Predictor::ExactGp(p) => p.write(w, prefix),
            Predictor::SparseGp(p) => p.write(w, prefix),
            Predictor::Ensemble(p) => p.write(w, prefix),
        };
        let v = serde_json::json!({ "kind": self.kind(), "meta": meta });
        Ok(v.to_string())
    }

    pub(crate) fn read(
        r: &TensorReader<'_>,
        prefix: &str,
        meta_json: &str,
    ) -> Result<Self, PredictorError> {
        let v: serde_json::Value = serde_json::from_str(meta_json).map_err(TensorError::from)?;
        let kind = v.get("kind").and_then(|k| k.as_str()).unwrap_or("");
        let meta = v.get("meta").cloned().unwrap_or(serde_json::Value::Null);
        Ok(match kind {
            "mc_dropout" => Predictor::McDropout(McDropout::read(r, prefix, meta)?),
            "exact_gp" => Predictor::ExactGp(ExactGp::read(r, prefix, meta)?),
            "sparse_gp" => Predictor::SparseGp(SparseGp::read(r, prefix, meta)?),
            "ensemble" => Predictor::Ensemble(Ensemble::read(r, prefix, meta)?),
            other => {
                return Err(PredictorError::Config(format!(
                    "unknown predictor kind {other:?}"
                )))
            }
        })
    }
}

impl ErrorPredictor for Predictor {
    fn input_dim(&self) -> usize {
        self.inner().input_dim()
    }
    fn predict(&self, state: &[f64], key: u64) -> ErrorEstimate {
        self.inner().predict(state, key)
    }
    fn predict_batch(&self, states: &DMatrix<f64>, key: u64) -> Vec<ErrorEstimate> {
        self.inner().predict_batch(states, key)
    }
}

/// Checks fit inputs shared by every predictor.
pub(crate) fn check_xy(x: &DMatrix<f64>, y: &[f64], min: usize) -> Result<(), PredictorError> {
    if x.ncols() != y.len() {
        return Err(PredictorError::Data(format!(
            "{} states, {} targets",
            x.ncols(),
            y.len()
        )));
    }
    if x.ncols() < min {
        return Err(PredictorError::Data(format!(
            "{} samples, need at least {min}",
            x.ncols()
        )));
    }
    if x.nrows() == 0 {
        return Err(PredictorError::Data("zero-dimensional states".into()));
    }
    if !x.iter().chain(y).all(|v| v.is_finite()) {
        return Err(PredictorError::Data("non-finite value".into()));
    }
    Ok(())
}

/// A predictor's metadata as JSON (plain numbers and lists: serialising cannot fail; a
/// non-finite number becomes null).
pub(crate) fn meta_to<T: Serialize>(meta: &T) -> serde_json::Value {
    serde_json::to_value(meta).unwrap_or(serde_json::Value::Null)
}

/// Parses metadata written by [`meta_to`].
pub(crate) fn meta_from<T: serde::de::DeserializeOwned>(
    v: serde_json::Value,
) -> Result<T, PredictorError> {
    serde_json::from_value(v).map_err(|e| PredictorError::Tensor(TensorError::Json(e)))
}
