//! [`ExactGp`]: the exact GP posterior on all training points, its predictions and its file
//! layout.

use nalgebra::{DMatrix, DVector};

use super::hyper::{fit_hyper, lml_and_grad};
use super::kernel::{cross_kernel_gemm, kernel_column, scale_cols, sym_kernel, RbfHyper};
use super::{
    checked_prepare, dot, estimate, scaled_query, GpConfig, GpMeta, Last, Prepared, SCRATCH,
};
use crate::core::linalg::{self, forward_subst};
use crate::core::predictor::{ErrorEstimate, ErrorPredictor, PredictorError};
use crate::core::standardize::Standardizer;
use crate::core::tensors::{TensorReader, TensorWriter};

/// An exact GP on all its training points.
#[derive(Debug, Clone, PartialEq)]
pub struct ExactGp {
    x_norm: Standardizer,
    /// Training inputs, standardised and divided by the length scales (`d x n`).
    xs: DMatrix<f64>,
    /// Standardised (unscaled) training inputs, kept for serialisation.
    x_train: DMatrix<f64>,
    yn: DVector<f64>,
    y_mean: f64,
    y_std: f64,
    hyper: RbfHyper,
    alpha_diag: f64,
    l: DMatrix<f64>,
    alpha: DVector<f64>,
    lml: f64,
}

impl ExactGp {
    /// Fits hyperparameters by maximising the log marginal likelihood, then the posterior.
    pub fn fit(
        cfg: &GpConfig,
        x: &DMatrix<f64>,
        y: &[f64],
        seed: u64,
    ) -> Result<Self, PredictorError> {
        let p = checked_prepare(cfg, x, y, 2)?;
        let hf = fit_hyper(cfg, &p.xs, &p.yn, seed)?;
        let mut gp = Self::from_parts(p, hf.hyper, cfg.alpha)?;
        gp.lml = hf.lml;
        Ok(gp)
    }

    /// The posterior for fixed hyperparameters (no search).
    pub fn fit_fixed(
        cfg: &GpConfig,
        x: &DMatrix<f64>,
        y: &[f64],
        hyper: RbfHyper,
    ) -> Result<Self, PredictorError> {
        Self::from_parts(checked_prepare(cfg, x, y, 1)?, hyper, cfg.alpha)
    }

    /// The posterior on prepared data for hyperparameters `hyper`.
    fn from_parts(p: Prepared, hyper: RbfHyper, alpha_diag: f64) -> Result<Self, PredictorError> {
        let Prepared {
            x_norm,
            xs: x_train,
            y_mean,
            y_std,
            yn,
        } = p;
        hyper.check(x_train.nrows())?;
        let n = x_train.ncols();
        let xs = scale_cols(&x_train, &hyper.length_scales);
        let mut l = sym_kernel(&xs) * hyper.amplitude;
        for i in 0..n {
            l[(i, i)] += hyper.noise + alpha_diag;
        }
        if !linalg::cholesky_in_place(&mut l) {
            return Err(PredictorError::Linalg(
                "covariance not positive definite".into(),
            ));
        }
        let alpha = DVector::from_vec(linalg::chol_solve(&l, yn.as_slice()));
        let logdet_half: f64 = l.diagonal().iter().map(|v| v.ln()).sum();
        let lml = -0.5 * yn.dot(&alpha)
            - logdet_half
            - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln();
        Ok(ExactGp {
            x_norm,
            xs,
            x_train,
            yn,
            y_mean,
            y_std,
            hyper,
            alpha_diag,
            l,
            alpha,
            lml,
        })
    }

    pub fn hyper(&self) -> &RbfHyper {
        &self.hyper
    }
    /// Log marginal likelihood of the normalised targets at the fitted hyperparameters.
    pub fn log_marginal_likelihood(&self) -> f64 {
        self.lml
    }
    pub fn len(&self) -> usize {
        self.xs.ncols()
    }
    pub fn is_empty(&self) -> bool {
        self.xs.ncols() == 0
    }

    /// Log marginal likelihood at hyperparameters `hyper` on this GP's training data.
    pub fn lml_at(&self, hyper: &RbfHyper, cfg: &GpConfig) -> Option<f64> {
        let mut theta: Vec<f64> = hyper.length_scales.iter().map(|l| l.ln()).collect();
        theta.push(hyper.noise.ln());
        let mut c = cfg.clone();
        c.amplitude_init = hyper.amplitude;
        if c.fit_amplitude {
            theta.push(hyper.amplitude.ln());
        }
        lml_and_grad(&self.x_train, &self.yn, &theta, &c, false).map(|(l, _)| l)
    }

    pub(crate) fn write(&self, w: &mut TensorWriter, prefix: &str) -> serde_json::Value {
        w.put_matrix(&format!("{prefix}.x_train"), &self.x_train.transpose());
        w.put_vec(&format!("{prefix}.y_train"), self.yn.as_slice());
        GpMeta::write(
            w,
            prefix,
            (&self.x_norm, &self.hyper),
            [self.alpha_diag, self.y_mean, self.y_std],
            Last::Lml(self.lml),
        )
    }

    pub(crate) fn read(
        r: &TensorReader<'_>,
        prefix: &str,
        meta: serde_json::Value,
    ) -> Result<Self, PredictorError> {
        let m: GpMeta = GpMeta::read(r, prefix, meta, Last::Lml)?;
        let d = m.hyper.length_scales.len();
        let xt = r
            .matrix_any_rows(&format!("{prefix}.x_train"), d)?
            .transpose();
        let yn = r.dvector(&format!("{prefix}.y_train"), xt.ncols())?;
        let x_norm = m.read_x_norm(r, prefix)?;
        if !(m.targets_ok() && m.alpha >= 0.0) {
            return Err(PredictorError::Config("bad target normalisation".into()));
        }
        let p = Prepared {
            x_norm,
            xs: xt,
            y_mean: m.y_mean,
            y_std: m.y_std,
            yn,
        };
        let mut gp = Self::from_parts(p, m.hyper, m.alpha)?;
        gp.lml = m.last.value();
        Ok(gp)
    }
}

impl ErrorPredictor for ExactGp {
    fn input_dim(&self) -> usize {
        self.xs.nrows()
    }

    /// Deterministic: `key` is unused.
    fn predict(&self, state: &[f64], _key: u64) -> ErrorEstimate {
        let d = self.input_dim();
        if state.len() != d {
            return ErrorEstimate::NAN;
        }
        SCRATCH.with(|cell| {
            let mut g = cell.borrow_mut();
            let (xq, kv, _) = &mut *g;
            scaled_query(&self.x_norm, &self.hyper.length_scales, state, xq);
            kv.resize(self.len(), 0.0);
            kernel_column(&self.xs, xq, self.hyper.amplitude, kv);
            let mean = dot(kv, self.alpha.as_slice());
            forward_subst(&self.l, kv);
            let var = (self.hyper.amplitude + self.hyper.noise - dot(kv, kv)).max(0.0);
            estimate(mean, var, self.y_mean, self.y_std)
        })
    }

    /// Batched: one cross covariance and one blocked triangular solve for all columns.
    fn predict_batch(&self, states: &DMatrix<f64>, _key: u64) -> Vec<ErrorEstimate> {
        if states.nrows() != self.input_dim() {
            return vec![ErrorEstimate::NAN; states.ncols()];
        }
        let q = scale_cols(&self.x_norm.apply_matrix(states), &self.hyper.length_scales);
        let mut v = cross_kernel_gemm(&self.xs, &q, self.hyper.amplitude); // n x q
        let mean = v.tr_mul(&self.alpha);
        linalg::solve_lower_in_place(&self.l, 0, &mut v);
        (0..q.ncols())
            .map(|j| {
                let var =
                    (self.hyper.amplitude + self.hyper.noise - v.column(j).norm_squared()).max(0.0);
                estimate(mean[j], var, self.y_mean, self.y_std)
            })
            .collect()
    }
}
