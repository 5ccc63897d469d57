//! The GP predictors' settings ([`GpConfig`]) and the choice of the sparse GP's inducing
//! inputs ([`InducingInit`]).

use serde::{Deserialize, Serialize};

use crate::core::predictor::PredictorError;

/// Settings of the GP predictors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GpConfig {
    /// Largest data set fitted exactly (used by `Predictor::fit`); above it, sparse.
    pub exact_max: usize,
    /// Number of inducing points of the sparse GP.
    pub inducing: usize,
    /// How the sparse GP picks its inducing points among the training inputs.
    pub inducing_init: InducingInit,
    /// Size of the random subset the sparse GP fits its hyperparameters on.
    pub hyper_subset: usize,
    /// Random restarts of the hyperparameter search (besides the initial values).
    pub restarts: usize,
    pub max_iter: usize,
    /// Stop when an iteration lowers -lml by less than this, relatively (scipy's L-BFGS-B
    /// `factr = 1e7` that sklearn uses, times machine epsilon: 2.2e-9).
    pub ftol: f64,
    /// Stop when the largest projected-gradient component is below this (scipy's `pgtol`).
    pub gtol: f64,
    /// Standardise inputs before the kernel (sklearn does not; length scales are then in
    /// standardised units).
    pub normalize_x: bool,
    pub fit_amplitude: bool,
    pub length_scale_init: f64,
    pub noise_init: f64,
    pub amplitude_init: f64,
    /// Bounds of every hyperparameter (sklearn: 1e-5..1e5).
    pub bounds: (f64, f64),
    /// Added to the diagonal of the training covariance (sklearn's `alpha`).
    pub alpha: f64,
}

impl Default for GpConfig {
    fn default() -> Self {
        GpConfig {
            exact_max: 2000,
            inducing: 512,
            inducing_init: InducingInit::KMeansPlusPlus,
            hyper_subset: 500,
            restarts: 2,
            max_iter: 200,
            ftol: 1e7 * f64::EPSILON,
            gtol: 1e-5,
            normalize_x: true,
            fit_amplitude: false,
            length_scale_init: 1.0,
            noise_init: 0.1,
            amplitude_init: 1.0,
            bounds: (1e-5, 1e5),
            alpha: 1e-10,
        }
    }
}

impl GpConfig {
    /// The settings for retraining between episodes of a running loop (the arbiter's `gp_*`
    /// parameter defaults): exact up to 300 samples, then sparse with 256 inducing points and
    /// hyperparameters from one L-BFGS start (at most 100 iterations) on 300 samples.
    pub fn in_loop() -> Self {
        GpConfig {
            exact_max: 300,
            inducing: 256,
            hyper_subset: 300,
            restarts: 0,
            max_iter: 100,
            ..GpConfig::default()
        }
    }

    pub fn check(&self) -> Result<(), PredictorError> {
        let bad = |what: &str| Err(PredictorError::Config(format!("GP: {what}")));
        if !(self.bounds.0 > 0.0 && self.bounds.1 > self.bounds.0) {
            return bad(&format!(
                "bounds must be 0 < low < high, got {:?}",
                self.bounds
            ));
        }
        if !(self.length_scale_init > 0.0 && self.noise_init > 0.0 && self.amplitude_init > 0.0) {
            return bad("initial length scale, noise and amplitude must be > 0");
        }
        if !(self.alpha >= 0.0 && self.ftol >= 0.0 && self.gtol >= 0.0) {
            return bad("alpha, ftol and gtol must be >= 0");
        }
        if self.inducing == 0 {
            return bad("inducing points must be > 0");
        }
        if self.hyper_subset < 2 {
            return bad(&format!(
                "the hyperparameter subset needs >= 2 samples, got {}",
                self.hyper_subset
            ));
        }
        Ok(())
    }
}

/// Choice of the sparse GP's inducing inputs (seeded either way).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InducingInit {
    /// k-means++ seeding in the length-scaled input space: well spread over the data.
    KMeansPlusPlus,
    /// A uniform random subset.
    Random,
}
