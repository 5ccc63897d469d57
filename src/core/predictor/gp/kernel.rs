//! The kernel: RBF with per-dimension length scales plus white noise ([`RbfHyper`]), and the
//! covariance matrices built from it on inputs already divided by the length scales.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::core::predictor::PredictorError;

/// Kernel hyperparameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RbfHyper {
    pub length_scales: Vec<f64>,
    pub amplitude: f64,
    pub noise: f64,
}

impl RbfHyper {
    pub(super) fn from_theta(theta: &[f64], d: usize, fit_amp: bool, amp0: f64) -> Self {
        RbfHyper {
            length_scales: theta[..d].iter().map(|t| t.exp()).collect(),
            noise: theta[d].exp(),
            amplitude: if fit_amp { theta[d + 1].exp() } else { amp0 },
        }
    }

    pub(super) fn check(&self, d: usize) -> Result<(), PredictorError> {
        let ok = self.length_scales.len() == d
            && self.length_scales.iter().all(|l| *l > 0.0 && l.is_finite())
            && self.amplitude > 0.0
            && self.amplitude.is_finite()
            && self.noise >= 0.0
            && self.noise.is_finite();
        if ok {
            Ok(())
        } else {
            Err(PredictorError::Config(format!(
                "bad hyperparameters {self:?}"
            )))
        }
    }
}

/// Columns of `x` divided by the length scales.
pub(super) fn scale_cols(x: &DMatrix<f64>, ls: &[f64]) -> DMatrix<f64> {
    let mut s = x.clone();
    for mut c in s.column_iter_mut() {
        for (v, l) in c.iter_mut().zip(ls) {
            *v /= l;
        }
    }
    s
}

#[inline]
pub(super) fn sqdist(a: &[f64], b: &[f64]) -> f64 {
    let mut s = 0.0;
    for i in 0..a.len() {
        let d = a[i] - b[i];
        s += d * d;
    }
    s
}

/// `amp * exp(-0.5 |a - b|^2)` for every column pair of the (already scaled) inputs.
pub(super) fn cross_kernel(a: &DMatrix<f64>, b: &DMatrix<f64>, amp: f64) -> DMatrix<f64> {
    let mut k = DMatrix::zeros(a.ncols(), b.ncols());
    for j in 0..b.ncols() {
        let bj = b.column(j);
        let bj = bj.as_slice();
        for i in 0..a.ncols() {
            k[(i, j)] = amp * (-0.5 * sqdist(a.column(i).as_slice(), bj)).exp();
        }
    }
    k
}

/// `exp(-0.5 |a_i - a_j|^2)` for every pair of columns of the (already scaled) inputs, both
/// triangles filled, computed once per pair.
pub(super) fn sym_kernel(a: &DMatrix<f64>) -> DMatrix<f64> {
    let n = a.ncols();
    let mut k = DMatrix::zeros(n, n);
    for j in 0..n {
        let aj = a.column(j);
        let aj = aj.as_slice();
        k[(j, j)] = 1.0;
        for i in j + 1..n {
            let v = (-0.5 * sqdist(a.column(i).as_slice(), aj)).exp();
            k[(i, j)] = v;
        }
    }
    for j in 1..n {
        for i in 0..j {
            k[(i, j)] = k[(j, i)];
        }
    }
    k
}

/// As [`cross_kernel`], with the squared distances from one matrix product
/// (`|a|^2 + |b|^2 - 2 a^T b`): O(m n d) as gemm, for the large cross covariances.
pub(super) fn cross_kernel_gemm(a: &DMatrix<f64>, b: &DMatrix<f64>, amp: f64) -> DMatrix<f64> {
    let na: Vec<f64> = a.column_iter().map(|c| c.norm_squared()).collect();
    let nb: Vec<f64> = b.column_iter().map(|c| c.norm_squared()).collect();
    let mut k = DMatrix::zeros(a.ncols(), b.ncols());
    k.gemm(-2.0, &a.transpose(), b, 0.0);
    for (j, mut col) in k.column_iter_mut().enumerate() {
        for (i, v) in col.iter_mut().enumerate() {
            let d2 = (*v + na[i] + nb[j]).max(0.0);
            *v = amp * (-0.5 * d2).exp();
        }
    }
    k
}

/// `amp * exp(-0.5 |c_j - q|^2)` for every column `c_j` of `centres` into `out[j]` (inputs
/// already scaled).
#[inline]
pub(super) fn kernel_column(centres: &DMatrix<f64>, q: &[f64], amp: f64, out: &mut [f64]) {
    for (j, c) in centres.column_iter().enumerate() {
        out[j] = amp * (-0.5 * sqdist(c.as_slice(), q)).exp();
    }
}
