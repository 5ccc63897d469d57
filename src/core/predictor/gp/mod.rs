//! Gaussian-process error predictors.
//!
//! Kernel: `amplitude * exp(-0.5 * sum_d ((x_d - x'_d) / l_d)^2) + noise * [x == x']`, i.e.
//! scikit-learn's `RBF(length_scale=[..]) + WhiteKernel()` (amplitude fixed at 1 unless
//! `fit_amplitude`, then `ConstantKernel * RBF + WhiteKernel`), with `alpha` (1e-10, sklearn's
//! default) added to the diagonal of the training covariance, and targets normalised to zero
//! mean and unit variance (`normalize_y=True`). The predictive std includes the white noise,
//! as sklearn's `predict(return_std=True)` does.
//!
//! Hyperparameters (log length scales, log noise, optionally log amplitude) maximise the log
//! marginal likelihood, with analytic gradients, by a box-constrained L-BFGS in log space
//! (bounds as sklearn's, 1e-5..1e5), from the initial values and from `restarts` random starts.
//!
//! Linear algebra: blocked Cholesky and triangular solves ([`crate::core::linalg`]); the
//! gradient's `K^-1` is built once per evaluation from the factor (lower triangle only).
//! The search stops as scipy's L-BFGS-B does for sklearn (`ftol`, `gtol`).
//!
//! [`SparseGp`]: m inducing points Z (k-means++ seeding in the length-scaled input space, or a
//! seeded random subset; all of the data when n <= m) and the collapsed variational (Titsias) /
//! DTC predictive, computed in O(n m^2) (one blocked `Kuf Kfu` product) plus O(m^3); its
//! hyperparameters are those of an exact GP fitted on a random subset of `hyper_subset` points
//! (default 500; all of them when n is no larger). With Z = X and the subset = all data it
//! equals the exact GP. [`GpConfig::exact_max`] is the switch point exact -> sparse.
//!
//! Files: [`GpConfig`] in `config`; the kernel and its covariance matrices in `kernel`; the
//! log marginal likelihood and the hyperparameter search in `hyper` (the L-BFGS itself is
//! [`crate::core::optim`]); [`ExactGp`] in `exact`; [`SparseGp`] and its inducing-point
//! choice in `sparse`. This file holds what both GPs share: the data normalisation, the
//! prediction scratch and the file layout of their common numbers.

mod config;
mod exact;
mod hyper;
mod kernel;
mod sparse;

pub use config::{GpConfig, InducingInit};
pub use exact::ExactGp;
pub use kernel::RbfHyper;
pub use sparse::SparseGp;

use std::cell::RefCell;

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::{check_xy, meta_to, ErrorEstimate, PredictorError};
use crate::core::standardize::Standardizer;
use crate::core::tensors::{TensorError, TensorReader, TensorWriter};

/// Normalised inputs and targets.
struct Prepared {
    x_norm: Standardizer,
    xs: DMatrix<f64>,
    y_mean: f64,
    y_std: f64,
    yn: DVector<f64>,
}

/// Checks the settings and the data (at least `min` samples), then [`prepare`]s them.
fn checked_prepare(
    cfg: &GpConfig,
    x: &DMatrix<f64>,
    y: &[f64],
    min: usize,
) -> Result<Prepared, PredictorError> {
    cfg.check()?;
    check_xy(x, y, min)?;
    Ok(prepare(cfg, x, y))
}

/// Standardises the inputs (if `cfg.normalize_x`) and normalises the targets to zero mean and
/// unit variance (a constant target keeps std 1).
fn prepare(cfg: &GpConfig, x: &DMatrix<f64>, y: &[f64]) -> Prepared {
    let x_norm = if cfg.normalize_x {
        Standardizer::fit(x)
    } else {
        Standardizer::identity(x.nrows())
    };
    let xs = x_norm.apply_matrix(x);
    let n = y.len() as f64;
    let y_mean = y.iter().sum::<f64>() / n;
    let mut y_std = (y.iter().map(|v| (v - y_mean).powi(2)).sum::<f64>() / n).sqrt();
    if y_std.is_nan() || y_std <= 0.0 {
        y_std = 1.0;
    }
    let yn = DVector::from_iterator(y.len(), y.iter().map(|v| (v - y_mean) / y_std));
    Prepared {
        x_norm,
        xs,
        y_mean,
        y_std,
        yn,
    }
}

/// The estimate in data units from the normalised predictive mean and variance.
#[inline]
fn estimate(mean: f64, var: f64, y_mean: f64, y_std: f64) -> ErrorEstimate {
    ErrorEstimate {
        mu: mean * y_std + y_mean,
        sigma: var.sqrt() * y_std,
    }
}

/// `state` standardised and divided by the length scales, into `xq` (resized).
#[inline]
fn scaled_query(x_norm: &Standardizer, ls: &[f64], state: &[f64], xq: &mut Vec<f64>) {
    xq.resize(state.len(), 0.0);
    x_norm.apply(state, xq);
    for (v, l) in xq.iter_mut().zip(ls) {
        *v /= l;
    }
}

thread_local! {
    /// Per-thread buffers of the single-state predictions (no allocation after warm-up).
    static SCRATCH: RefCell<(Vec<f64>, Vec<f64>, Vec<f64>)> = const { RefCell::new((Vec::new(), Vec::new(), Vec::new())) };
}

/// The one fitted number whose name differs between the GPs' files: the exact GP's log
/// marginal likelihood, the sparse GP's jitter. In the metadata it is the key `lml` or
/// `jitter` beside the others.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum Last {
    Lml(f64),
    Jitter(f64),
}

impl Last {
    fn value(self) -> f64 {
        match self {
            Last::Lml(v) | Last::Jitter(v) => v,
        }
    }
}

/// What both GPs store besides their own tensors: the kernel hyperparameters, the diagonal
/// `alpha`, the target normalisation and one more number [`Last`]. The tensor
/// `{prefix}.scalars` holds them bit-exact, `[length scales.., amplitude, noise, alpha,
/// y_mean, y_std, last]`; the JSON metadata repeats them for people to read (JSON floats need
/// not round-trip) and gives the input dimension.
#[derive(Serialize, Deserialize)]
struct GpMeta {
    hyper: RbfHyper,
    alpha: f64,
    y_mean: f64,
    y_std: f64,
    #[serde(flatten)]
    last: Last,
}

impl GpMeta {
    /// Writes `{prefix}.x_mean`, `{prefix}.x_scale` and `{prefix}.scalars`; the metadata.
    fn write(
        w: &mut TensorWriter,
        prefix: &str,
        (x_norm, hyper): (&Standardizer, &RbfHyper),
        [alpha, y_mean, y_std]: [f64; 3],
        last: Last,
    ) -> serde_json::Value {
        x_norm.write(w, &format!("{prefix}.x"));
        let mut v = hyper.length_scales.clone();
        v.extend([hyper.amplitude, hyper.noise]);
        v.extend([alpha, y_mean, y_std, last.value()]);
        w.put_vec(&format!("{prefix}.scalars"), &v);
        meta_to(&GpMeta {
            hyper: hyper.clone(),
            alpha,
            y_mean,
            y_std,
            last,
        })
    }

    /// Parses the metadata (whose last number must be of the kind `last` makes), then takes
    /// every number from `{prefix}.scalars`.
    fn read(
        r: &TensorReader<'_>,
        prefix: &str,
        meta: serde_json::Value,
        last: fn(f64) -> Last,
    ) -> Result<Self, PredictorError> {
        let mut m: Self = super::meta_from(meta)?;
        let want = last(f64::NAN);
        if std::mem::discriminant(&m.last) != std::mem::discriminant(&want) {
            let name = match want {
                Last::Lml(_) => "lml",
                Last::Jitter(_) => "jitter",
            };
            let e = <serde_json::Error as serde::de::Error>::missing_field(name);
            return Err(TensorError::Json(e).into());
        }
        let h = &mut m.hyper;
        let d = h.length_scales.len();
        let v = r.vec(&format!("{prefix}.scalars"), d + 6)?;
        h.length_scales.copy_from_slice(&v[..d]);
        h.amplitude = v[d];
        h.noise = v[d + 1];
        (m.alpha, m.y_mean, m.y_std) = (v[d + 2], v[d + 3], v[d + 4]);
        m.last = last(v[d + 5]);
        Ok(m)
    }

    /// The input standardiser stored by [`Self::write`].
    fn read_x_norm(
        &self,
        r: &TensorReader<'_>,
        prefix: &str,
    ) -> Result<Standardizer, PredictorError> {
        let d = self.hyper.length_scales.len();
        Ok(Standardizer::read(r, &format!("{prefix}.x"), d)?)
    }

    /// The target normalisation is usable: a finite mean, a positive finite std.
    fn targets_ok(&self) -> bool {
        self.y_std > 0.0 && self.y_std.is_finite() && self.y_mean.is_finite()
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
