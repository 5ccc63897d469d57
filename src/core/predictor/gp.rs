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

use std::cell::RefCell;

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::{check_xy, meta_from, ErrorEstimate, ErrorPredictor, PredictorError};
use crate::core::linalg;
use crate::core::nn::Standardizer;
use crate::core::rng;
use crate::core::tensors::{TensorReader, TensorWriter};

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

/// Kernel hyperparameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RbfHyper {
    pub length_scales: Vec<f64>,
    pub amplitude: f64,
    pub noise: f64,
}

impl RbfHyper {
    fn from_theta(theta: &[f64], d: usize, fit_amp: bool, amp0: f64) -> Self {
        RbfHyper {
            length_scales: theta[..d].iter().map(|t| t.exp()).collect(),
            noise: theta[d].exp(),
            amplitude: if fit_amp { theta[d + 1].exp() } else { amp0 },
        }
    }

    fn check(&self, d: usize) -> Result<(), PredictorError> {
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
fn scale_cols(x: &DMatrix<f64>, ls: &[f64]) -> DMatrix<f64> {
    let mut s = x.clone();
    for mut c in s.column_iter_mut() {
        for (v, l) in c.iter_mut().zip(ls) {
            *v /= l;
        }
    }
    s
}

#[inline]
fn sqdist(a: &[f64], b: &[f64]) -> f64 {
    let mut s = 0.0;
    for i in 0..a.len() {
        let d = a[i] - b[i];
        s += d * d;
    }
    s
}

/// `amp * exp(-0.5 |a - b|^2)` for every column pair of the (already scaled) inputs.
fn cross_kernel(a: &DMatrix<f64>, b: &DMatrix<f64>, amp: f64) -> DMatrix<f64> {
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
fn sym_kernel(a: &DMatrix<f64>) -> DMatrix<f64> {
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
fn cross_kernel_gemm(a: &DMatrix<f64>, b: &DMatrix<f64>, amp: f64) -> DMatrix<f64> {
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

/// `k` indices of columns of `x` by k-means++ seeding (D^2 sampling), sorted, seeded.
fn kmeans_pp(x: &DMatrix<f64>, k: usize, seed: u64) -> Vec<usize> {
    let n = x.ncols();
    if k >= n {
        return (0..n).collect();
    }
    let mut r = rng::rng_from_key(seed);
    let mut chosen = Vec::with_capacity(k);
    let mut taken = vec![false; n];
    let mut d2 = vec![f64::INFINITY; n];
    let mut next = rng::below(&mut r, n);
    for _ in 0..k {
        chosen.push(next);
        taken[next] = true;
        let c = x.column(next).clone_owned();
        let cs = c.as_slice();
        let mut total = 0.0;
        for (j, dj) in d2.iter_mut().enumerate() {
            let v = sqdist(x.column(j).as_slice(), cs);
            if v < *dj {
                *dj = v;
            }
            if taken[j] {
                *dj = 0.0;
            }
            total += *dj;
        }
        if total.is_nan() || total <= 0.0 {
            // every remaining point duplicates a chosen one: fill uniformly
            next = (0..n).find(|j| !taken[*j]).unwrap_or(0);
            continue;
        }
        let mut u = rng::uniform(&mut r) * total;
        next = n - 1;
        for (j, dj) in d2.iter().enumerate() {
            u -= dj;
            if u < 0.0 && *dj > 0.0 {
                next = j;
                break;
            }
        }
        while taken[next] {
            next = (next + 1) % n;
        }
    }
    chosen.sort_unstable();
    chosen
}

/// Log marginal likelihood (normalised targets) and, if asked, its gradient in log space.
/// One blocked Cholesky per call; the gradient needs `alpha alpha^T - K^-1`, with K^-1 built
/// from the factor by blocked triangular products (lower triangle only).
fn lml_and_grad(
    x: &DMatrix<f64>,
    y: &DVector<f64>,
    theta: &[f64],
    cfg: &GpConfig,
    grad: bool,
) -> Option<(f64, Vec<f64>)> {
    let d = x.nrows();
    let n = x.ncols();
    let h = RbfHyper::from_theta(theta, d, cfg.fit_amplitude, cfg.amplitude_init);
    let xs = scale_cols(x, &h.length_scales);
    let r = sym_kernel(&xs);
    let mut l = &r * h.amplitude;
    for i in 0..n {
        l[(i, i)] += h.noise + cfg.alpha;
    }
    if !linalg::cholesky_in_place(&mut l) {
        return None;
    }
    let a = linalg::chol_solve(&l, y.as_slice());
    let logdet_half: f64 = l.diagonal().iter().map(|v| v.ln()).sum();
    let lml = -0.5 * dot(y.as_slice(), &a)
        - logdet_half
        - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln();
    if !lml.is_finite() {
        return None;
    }
    if !grad {
        return Some((lml, Vec::new()));
    }
    let kinv = linalg::inverse_lower_from_factor(&l);
    drop(l);
    let mut g = vec![0.0; theta.len()];
    let mut diag_sum = 0.0;
    let ks = kinv.as_slice();
    let rs = r.as_slice();
    let mut acc = vec![0.0; d];
    let mut amp_acc = 0.0;
    for i in 0..n {
        let xi = xs.column(i);
        let xi = xi.as_slice();
        let ai = a[i];
        // column i, rows j > i: contiguous in the column-major lower triangles
        for j in i + 1..n {
            let w = ai * a[j] - ks[i * n + j];
            let c = w * rs[i * n + j];
            let xj = xs.column(j);
            let xj = xj.as_slice();
            for dim in 0..d {
                let dd = xi[dim] - xj[dim];
                acc[dim] += c * dd * dd;
            }
            amp_acc += c;
        }
        diag_sum += ai * ai - ks[i * n + i];
    }
    for dim in 0..d {
        g[dim] = h.amplitude * acc[dim];
    }
    g[d] = 0.5 * h.noise * diag_sum;
    if cfg.fit_amplitude {
        g[d + 1] = h.amplitude * amp_acc + 0.5 * h.amplitude * diag_sum;
    }
    Some((lml, g))
}

/// Minimises `f` within the box [lo, hi] by projected L-BFGS with backtracking (Armijo).
fn minimize_box(
    mut f: impl FnMut(&[f64]) -> Option<(f64, Vec<f64>)>,
    x0: &[f64],
    lo: f64,
    hi: f64,
    max_iter: usize,
    (ftol, gtol): (f64, f64),
) -> Option<(Vec<f64>, f64)> {
    const MEM: usize = 10;
    let n = x0.len();
    let clamp = |v: &mut Vec<f64>| v.iter_mut().for_each(|x| *x = x.clamp(lo, hi));
    let mut x = x0.to_vec();
    clamp(&mut x);
    let (mut fx, mut g) = f(&x)?;
    let mut ss: Vec<Vec<f64>> = Vec::new();
    let mut yy: Vec<Vec<f64>> = Vec::new();
    for it in 0..max_iter {
        let free: Vec<bool> = (0..n)
            .map(|i| !((x[i] <= lo && g[i] > 0.0) || (x[i] >= hi && g[i] < 0.0)))
            .collect();
        let q0: Vec<f64> = (0..n).map(|i| if free[i] { g[i] } else { 0.0 }).collect();
        let pg = q0.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        if pg < gtol {
            break;
        }
        // two-loop recursion
        let mut q = q0.clone();
        let k = ss.len();
        let mut alphas = vec![0.0; k];
        for i in (0..k).rev() {
            let rho = 1.0 / dot(&yy[i], &ss[i]);
            alphas[i] = rho * dot(&ss[i], &q);
            axpy(-alphas[i], &yy[i], &mut q);
        }
        if k > 0 {
            let gamma = dot(&ss[k - 1], &yy[k - 1]) / dot(&yy[k - 1], &yy[k - 1]);
            q.iter_mut().for_each(|v| *v *= gamma);
        }
        for i in 0..k {
            let rho = 1.0 / dot(&yy[i], &ss[i]);
            let beta = rho * dot(&yy[i], &q);
            axpy(alphas[i] - beta, &ss[i], &mut q);
        }
        let mut dir: Vec<f64> = (0..n).map(|i| if free[i] { -q[i] } else { 0.0 }).collect();
        if dot(&dir, &q0) >= 0.0 {
            ss.clear();
            yy.clear();
            dir = q0.iter().map(|v| -v).collect();
        }
        let mut t = if k == 0 { (1.0 / pg).min(1.0) } else { 1.0 };
        let mut accepted = None;
        for _ in 0..40 {
            let mut xn: Vec<f64> = (0..n).map(|i| x[i] + t * dir[i]).collect();
            clamp(&mut xn);
            let step: Vec<f64> = (0..n).map(|i| xn[i] - x[i]).collect();
            let decrease = dot(&g, &step);
            if decrease < 0.0 {
                if let Some((fnew, gnew)) = f(&xn) {
                    if fnew <= fx + 1e-4 * decrease {
                        accepted = Some((xn, fnew, gnew, step));
                        break;
                    }
                }
            }
            t *= 0.5;
        }
        let Some((xn, fnew, gnew, step)) = accepted else {
            if ss.is_empty() {
                break;
            }
            ss.clear();
            yy.clear();
            continue;
        };
        let yv: Vec<f64> = (0..n).map(|i| gnew[i] - g[i]).collect();
        if dot(&step, &yv) > 1e-12 {
            if ss.len() == MEM {
                ss.remove(0);
                yy.remove(0);
            }
            ss.push(step);
            yy.push(yv);
        }
        let rel = (fx - fnew) / fx.abs().max(fnew.abs()).max(1.0);
        x = xn;
        fx = fnew;
        g = gnew;
        if rel < ftol && it > 0 {
            break;
        }
    }
    Some((x, fx))
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
fn axpy(a: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

/// Result of a hyperparameter search.
struct HyperFit {
    hyper: RbfHyper,
    lml: f64,
}

fn fit_hyper(
    cfg: &GpConfig,
    x: &DMatrix<f64>,
    y: &DVector<f64>,
    seed: u64,
) -> Result<HyperFit, PredictorError> {
    let d = x.nrows();
    let np = d + 1 + usize::from(cfg.fit_amplitude);
    let (lo, hi) = (cfg.bounds.0.ln(), cfg.bounds.1.ln());
    let mut starts = Vec::new();
    let mut t0 = vec![cfg.length_scale_init.ln(); d];
    t0.push(cfg.noise_init.ln());
    if cfg.fit_amplitude {
        t0.push(cfg.amplitude_init.ln());
    }
    starts.push(t0);
    let mut r = rng::rng_from_key(rng::derive(seed, 0x6B));
    for _ in 0..cfg.restarts {
        let mut t = Vec::with_capacity(np);
        for _ in 0..d {
            t.push(cfg.length_scale_init.ln() + (rng::uniform(&mut r) * 2.0 - 1.0) * 10f64.ln());
        }
        t.push((1e-3f64).ln() + rng::uniform(&mut r) * (1e3f64).ln());
        if cfg.fit_amplitude {
            t.push((rng::uniform(&mut r) * 2.0 - 1.0) * 10f64.ln());
        }
        starts.push(t);
    }
    let mut best: Option<(Vec<f64>, f64)> = None;
    for s in &starts {
        let res = minimize_box(
            |th| {
                lml_and_grad(x, y, th, cfg, true).map(|(l, g)| (-l, g.iter().map(|v| -v).collect()))
            },
            s,
            lo,
            hi,
            cfg.max_iter,
            (cfg.ftol, cfg.gtol),
        );
        if let Some((th, f)) = res {
            if best.as_ref().is_none_or(|b| f < b.1) {
                best = Some((th, f));
            }
        }
    }
    let (theta, f) = best.ok_or_else(|| {
        PredictorError::Linalg("no hyperparameter start gave a positive definite covariance".into())
    })?;
    Ok(HyperFit {
        hyper: RbfHyper::from_theta(&theta, d, cfg.fit_amplitude, cfg.amplitude_init),
        lml: -f,
    })
}

/// Normalised inputs and targets.
struct Prepared {
    x_norm: Standardizer,
    xs: DMatrix<f64>,
    y_mean: f64,
    y_std: f64,
    yn: DVector<f64>,
}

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

use linalg::forward_subst;

thread_local! {
    static SCRATCH: RefCell<(Vec<f64>, Vec<f64>, Vec<f64>)> = const { RefCell::new((Vec::new(), Vec::new(), Vec::new())) };
}

#[derive(Serialize, Deserialize)]
struct ExactMeta {
    hyper: RbfHyper,
    alpha: f64,
    y_mean: f64,
    y_std: f64,
    lml: f64,
}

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
        cfg.check()?;
        check_xy(x, y, 2)?;
        let p = prepare(cfg, x, y);
        let hf = fit_hyper(cfg, &p.xs, &p.yn, seed)?;
        let mut gp = Self::with_hyper_prepared(p, hf.hyper, cfg.alpha)?;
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
        cfg.check()?;
        check_xy(x, y, 1)?;
        Self::with_hyper_prepared(prepare(cfg, x, y), hyper, cfg.alpha)
    }

    fn with_hyper_prepared(
        p: Prepared,
        hyper: RbfHyper,
        alpha_diag: f64,
    ) -> Result<Self, PredictorError> {
        Self::from_parts(p.x_norm, p.xs, p.yn, p.y_mean, p.y_std, hyper, alpha_diag)
    }

    fn from_parts(
        x_norm: Standardizer,
        x_train: DMatrix<f64>,
        yn: DVector<f64>,
        y_mean: f64,
        y_std: f64,
        hyper: RbfHyper,
        alpha_diag: f64,
    ) -> Result<Self, PredictorError> {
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
        w.put_vec(&format!("{prefix}.x_mean"), &self.x_norm.mean);
        w.put_vec(&format!("{prefix}.x_scale"), &self.x_norm.scale);
        put_scalars(
            w,
            prefix,
            &self.hyper,
            [self.alpha_diag, self.y_mean, self.y_std, self.lml],
        );
        let meta = ExactMeta {
            hyper: self.hyper.clone(),
            alpha: self.alpha_diag,
            y_mean: self.y_mean,
            y_std: self.y_std,
            lml: self.lml,
        };
        serde_json::to_value(meta).unwrap_or(serde_json::Value::Null)
    }

    pub(crate) fn read(
        r: &TensorReader<'_>,
        prefix: &str,
        meta: serde_json::Value,
    ) -> Result<Self, PredictorError> {
        let mut m: ExactMeta = meta_from(meta)?;
        let d = m.hyper.length_scales.len();
        let [a, ym, ys, l] = get_scalars(r, prefix, &mut m.hyper)?;
        (m.alpha, m.y_mean, m.y_std, m.lml) = (a, ym, ys, l);
        let xt = r
            .matrix_any_rows(&format!("{prefix}.x_train"), d)?
            .transpose();
        let yn = r.dvector(&format!("{prefix}.y_train"), xt.ncols())?;
        let x_norm = Standardizer {
            mean: r.vec(&format!("{prefix}.x_mean"), d)?,
            scale: r.vec(&format!("{prefix}.x_scale"), d)?,
        };
        if !(m.y_std > 0.0 && m.y_std.is_finite() && m.y_mean.is_finite() && m.alpha >= 0.0) {
            return Err(PredictorError::Config("bad target normalisation".into()));
        }
        let mut gp = Self::from_parts(x_norm, xt, yn, m.y_mean, m.y_std, m.hyper, m.alpha)?;
        gp.lml = m.lml;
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
            xq.resize(d, 0.0);
            kv.resize(self.len(), 0.0);
            self.x_norm.apply(state, xq);
            for (v, l) in xq.iter_mut().zip(&self.hyper.length_scales) {
                *v /= l;
            }
            for (j, c) in self.xs.column_iter().enumerate() {
                kv[j] = self.hyper.amplitude * (-0.5 * sqdist(c.as_slice(), xq)).exp();
            }
            let mean = dot(kv, self.alpha.as_slice());
            forward_subst(&self.l, kv);
            let var = (self.hyper.amplitude + self.hyper.noise - dot(kv, kv)).max(0.0);
            ErrorEstimate {
                mu: mean * self.y_std + self.y_mean,
                sigma: var.sqrt() * self.y_std,
            }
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
                ErrorEstimate {
                    mu: mean[j] * self.y_std + self.y_mean,
                    sigma: var.sqrt() * self.y_std,
                }
            })
            .collect()
    }
}

#[derive(Serialize, Deserialize)]
struct SparseMeta {
    hyper: RbfHyper,
    alpha: f64,
    y_mean: f64,
    y_std: f64,
    jitter: f64,
}

/// A sparse GP with inducing points (collapsed variational / DTC predictive).
#[derive(Debug, Clone, PartialEq)]
pub struct SparseGp {
    x_norm: Standardizer,
    /// Inducing inputs, standardised (`d x m`).
    z: DMatrix<f64>,
    /// Inducing inputs divided by the length scales.
    zs: DMatrix<f64>,
    y_mean: f64,
    y_std: f64,
    hyper: RbfHyper,
    alpha_diag: f64,
    jitter: f64,
    luu: DMatrix<f64>,
    lb: DMatrix<f64>,
    c: DVector<f64>,
}

impl SparseGp {
    pub fn fit(
        cfg: &GpConfig,
        x: &DMatrix<f64>,
        y: &[f64],
        seed: u64,
    ) -> Result<Self, PredictorError> {
        cfg.check()?;
        check_xy(x, y, 2)?;
        let p = prepare(cfg, x, y);
        let n = y.len();
        let hyper = if n <= cfg.hyper_subset {
            fit_hyper(cfg, &p.xs, &p.yn, seed)?.hyper
        } else {
            let idx = subset(n, cfg.hyper_subset, rng::derive(seed, 0x5B));
            let xsub = p.xs.select_columns(idx.iter());
            // the subset's own normalisation of y would differ slightly; use the global one
            let ysub = DVector::from_iterator(idx.len(), idx.iter().map(|&i| p.yn[i]));
            fit_hyper(cfg, &xsub, &ysub, seed)?.hyper
        };
        let zidx = if n <= cfg.inducing {
            (0..n).collect()
        } else {
            match cfg.inducing_init {
                InducingInit::Random => subset(n, cfg.inducing, rng::derive(seed, 0x1D)),
                InducingInit::KMeansPlusPlus => kmeans_pp(
                    &scale_cols(&p.xs, &hyper.length_scales),
                    cfg.inducing,
                    rng::derive(seed, 0x1D),
                ),
            }
        };
        let z = p.xs.select_columns(zidx.iter());
        Self::from_inducing(cfg, p, z, hyper)
    }

    /// The sparse posterior for fixed hyperparameters and inducing inputs `z` given in data
    /// units (`d x m`).
    pub fn fit_fixed(
        cfg: &GpConfig,
        x: &DMatrix<f64>,
        y: &[f64],
        z: &DMatrix<f64>,
        hyper: RbfHyper,
    ) -> Result<Self, PredictorError> {
        cfg.check()?;
        check_xy(x, y, 1)?;
        let p = prepare(cfg, x, y);
        let zs = p.x_norm.apply_matrix(z);
        Self::from_inducing(cfg, p, zs, hyper)
    }

    fn from_inducing(
        cfg: &GpConfig,
        p: Prepared,
        z: DMatrix<f64>,
        hyper: RbfHyper,
    ) -> Result<Self, PredictorError> {
        hyper.check(z.nrows())?;
        let amp = hyper.amplitude;
        let s2 = hyper.noise + cfg.alpha;
        if s2.is_nan() || s2 <= 0.0 {
            return Err(PredictorError::Config(
                "the sparse GP needs a positive noise".into(),
            ));
        }
        let zs = scale_cols(&z, &hyper.length_scales);
        let xs = scale_cols(&p.xs, &hyper.length_scales);
        let kuf = cross_kernel_gemm(&zs, &xs, amp); // m x n
        let kuu0 = cross_kernel(&zs, &zs, amp);
        // P = Kuf Kfu (O(n m^2), lower-blocked gemm), b = Kuf y
        let b0 = &kuf * &p.yn;
        let pm = linalg::syrk_lower(&kuf);
        drop(kuf);
        // Jitter on Kuu starts negligible and grows tenfold until both Kuu and
        // B = I + Luu^-1 P Luu^-T / s2 factor: with a small fitted noise and close inducing
        // points, rounding makes B indefinite at the smallest jitter (seen at n = 8000, m = 256).
        let mut jitter = 1e-10 * amp;
        let (luu, lb, c) = loop {
            if let Some(f) = Self::factor(&kuu0, &pm, &b0, s2, jitter) {
                break f;
            }
            jitter *= 10.0;
            if jitter > 1e-2 * amp {
                return Err(PredictorError::Linalg(
                    "inducing covariance not positive definite at any jitter up to 1e-2".into(),
                ));
            }
        };
        Ok(SparseGp {
            x_norm: p.x_norm,
            z,
            zs,
            y_mean: p.y_mean,
            y_std: p.y_std,
            hyper,
            alpha_diag: cfg.alpha,
            jitter,
            luu,
            lb,
            c,
        })
    }

    /// Luu = chol(Kuu + jitter I), Lb = chol(B) and c = Lb^-1 Luu^-1 b / s2, or `None` when
    /// a factorisation fails at this jitter.
    fn factor(
        kuu0: &DMatrix<f64>,
        pm: &DMatrix<f64>,
        b0: &DVector<f64>,
        s2: f64,
        jitter: f64,
    ) -> Option<(DMatrix<f64>, DMatrix<f64>, DVector<f64>)> {
        let m = kuu0.nrows();
        let mut luu = kuu0.clone();
        for i in 0..m {
            luu[(i, i)] += jitter;
        }
        if !linalg::cholesky_in_place(&mut luu) {
            return None;
        }
        let mut t = pm.clone();
        linalg::solve_lower_in_place(&luu, 0, &mut t); // Luu^-1 P
        let mut bm = t.transpose();
        linalg::solve_lower_in_place(&luu, 0, &mut bm); // Luu^-1 (Luu^-1 P)^T
        bm = (&bm + bm.transpose()) * 0.5;
        bm /= s2;
        for i in 0..m {
            bm[(i, i)] += 1.0;
        }
        let mut b = b0.as_slice().to_vec();
        forward_subst(&luu, &mut b);
        if !linalg::cholesky_in_place(&mut bm) {
            return None;
        }
        let mut c = b;
        forward_subst(&bm, &mut c);
        Some((luu, bm, DVector::from_vec(c) / s2))
    }

    pub fn hyper(&self) -> &RbfHyper {
        &self.hyper
    }
    pub fn num_inducing(&self) -> usize {
        self.z.ncols()
    }

    pub(crate) fn write(&self, w: &mut TensorWriter, prefix: &str) -> serde_json::Value {
        w.put_matrix(&format!("{prefix}.z"), &self.z.transpose());
        w.put_matrix(&format!("{prefix}.luu"), &self.luu);
        w.put_matrix(&format!("{prefix}.lb"), &self.lb);
        w.put_vec(&format!("{prefix}.c"), self.c.as_slice());
        w.put_vec(&format!("{prefix}.x_mean"), &self.x_norm.mean);
        w.put_vec(&format!("{prefix}.x_scale"), &self.x_norm.scale);
        put_scalars(
            w,
            prefix,
            &self.hyper,
            [self.alpha_diag, self.y_mean, self.y_std, self.jitter],
        );
        let meta = SparseMeta {
            hyper: self.hyper.clone(),
            alpha: self.alpha_diag,
            y_mean: self.y_mean,
            y_std: self.y_std,
            jitter: self.jitter,
        };
        serde_json::to_value(meta).unwrap_or(serde_json::Value::Null)
    }

    pub(crate) fn read(
        r: &TensorReader<'_>,
        prefix: &str,
        meta: serde_json::Value,
    ) -> Result<Self, PredictorError> {
        let mut m: SparseMeta = meta_from(meta)?;
        let d = m.hyper.length_scales.len();
        let [a, ym, ys, j] = get_scalars(r, prefix, &mut m.hyper)?;
        (m.alpha, m.y_mean, m.y_std, m.jitter) = (a, ym, ys, j);
        m.hyper.check(d)?;
        let z = r.matrix_any_rows(&format!("{prefix}.z"), d)?.transpose();
        let nm = z.ncols();
        let luu = r.matrix(&format!("{prefix}.luu"), nm, nm)?;
        let lb = r.matrix(&format!("{prefix}.lb"), nm, nm)?;
        let c = r.dvector(&format!("{prefix}.c"), nm)?;
        let x_norm = Standardizer {
            mean: r.vec(&format!("{prefix}.x_mean"), d)?,
            scale: r.vec(&format!("{prefix}.x_scale"), d)?,
        };
        if !(m.y_std > 0.0 && m.y_std.is_finite() && m.y_mean.is_finite()) {
            return Err(PredictorError::Config("bad target normalisation".into()));
        }
        if luu
            .diagonal()
            .iter()
            .chain(lb.diagonal().iter())
            .any(|v| *v <= 0.0)
        {
            return Err(PredictorError::Config(
                "factor with a non-positive diagonal".into(),
            ));
        }
        let zs = scale_cols(&z, &m.hyper.length_scales);
        Ok(SparseGp {
            x_norm,
            z,
            zs,
            y_mean: m.y_mean,
            y_std: m.y_std,
            hyper: m.hyper,
            alpha_diag: m.alpha,
            jitter: m.jitter,
            luu,
            lb,
            c,
        })
    }
}

/// The fitted numbers, bit-exact (the JSON metadata repeats them for people to read, but JSON
/// floats need not round-trip): `[length scales.., amplitude, noise, a, b, c, d]`.
fn put_scalars(w: &mut TensorWriter, prefix: &str, h: &RbfHyper, rest: [f64; 4]) {
    let mut v = h.length_scales.clone();
    v.extend([h.amplitude, h.noise]);
    v.extend(rest);
    w.put_vec(&format!("{prefix}.scalars"), &v);
}

fn get_scalars(
    r: &TensorReader<'_>,
    prefix: &str,
    h: &mut RbfHyper,
) -> Result<[f64; 4], PredictorError> {
    let d = h.length_scales.len();
    let v = r.vec(&format!("{prefix}.scalars"), d + 6)?;
    h.length_scales.copy_from_slice(&v[..d]);
    h.amplitude = v[d];
    h.noise = v[d + 1];
    Ok([v[d + 2], v[d + 3], v[d + 4], v[d + 5]])
}

/// `k` distinct indices out of `n`, sorted, seeded.
fn subset(n: usize, k: usize, seed: u64) -> Vec<usize> {
    let mut r = rng::rng_from_key(seed);
    let mut idx: Vec<usize> = (0..n).collect();
    for i in 0..k.min(n) {
        let j = i + rng::below(&mut r, n - i);
        idx.swap(i, j);
    }
    idx.truncate(k.min(n));
    idx.sort_unstable();
    idx
}

impl ErrorPredictor for SparseGp {
    fn input_dim(&self) -> usize {
        self.z.nrows()
    }

    /// Deterministic: `key` is unused.
    fn predict(&self, state: &[f64], _key: u64) -> ErrorEstimate {
        let d = self.input_dim();
        if state.len() != d {
            return ErrorEstimate::NAN;
        }
        SCRATCH.with(|cell| {
            let mut g = cell.borrow_mut();
            let (xq, t1, t2) = &mut *g;
            let m = self.num_inducing();
            xq.resize(d, 0.0);
            t1.resize(m, 0.0);
            self.x_norm.apply(state, xq);
            for (v, l) in xq.iter_mut().zip(&self.hyper.length_scales) {
                *v /= l;
            }
            for (j, c) in self.zs.column_iter().enumerate() {
                t1[j] = self.hyper.amplitude * (-0.5 * sqdist(c.as_slice(), xq)).exp();
            }
            forward_subst(&self.luu, t1);
            t2.clear();
            t2.extend_from_slice(t1);
            forward_subst(&self.lb, t2);
            let mean = dot(t2, self.c.as_slice());
            let var =
                (self.hyper.amplitude + self.hyper.noise - dot(t1, t1) + dot(t2, t2)).max(0.0);
            ErrorEstimate {
                mu: mean * self.y_std + self.y_mean,
                sigma: var.sqrt() * self.y_std,
            }
        })
    }

    /// Batched: one cross covariance and two blocked triangular solves for all columns.
    fn predict_batch(&self, states: &DMatrix<f64>, _key: u64) -> Vec<ErrorEstimate> {
        if states.nrows() != self.input_dim() {
            return vec![ErrorEstimate::NAN; states.ncols()];
        }
        let q = scale_cols(&self.x_norm.apply_matrix(states), &self.hyper.length_scales);
        let mut v1 = cross_kernel_gemm(&self.zs, &q, self.hyper.amplitude); // m x q
        linalg::solve_lower_in_place(&self.luu, 0, &mut v1);
        let mut v2 = v1.clone();
        linalg::solve_lower_in_place(&self.lb, 0, &mut v2);
        let mean = v2.tr_mul(&self.c);
        (0..q.ncols())
            .map(|j| {
                let var = (self.hyper.amplitude + self.hyper.noise - v1.column(j).norm_squared()
                    + v2.column(j).norm_squared())
                .max(0.0);
                ErrorEstimate {
                    mu: mean[j] * self.y_std + self.y_mean,
                    sigma: var.sqrt() * self.y_std,
                }
            })
            .collect()
    }
}
