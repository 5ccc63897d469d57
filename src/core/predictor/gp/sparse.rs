//! [`SparseGp`]: m inducing points (k-means++ or a random subset of the training inputs) and
//! the collapsed variational (Titsias) / DTC predictive, its predictions and its file layout.

use nalgebra::{DMatrix, DVector};

use super::hyper::fit_hyper;
use super::kernel::{cross_kernel, cross_kernel_gemm, kernel_column, scale_cols, sqdist, RbfHyper};
use super::{
    checked_prepare, dot, estimate, scaled_query, GpConfig, GpMeta, InducingInit, Last, Prepared,
    SCRATCH,
};
use crate::core::linalg::{self, forward_subst};
use crate::core::predictor::{ErrorEstimate, ErrorPredictor, PredictorError};
use crate::core::rng;
use crate::core::standardize::Standardizer;
use crate::core::tensors::{TensorReader, TensorWriter};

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
        let p = checked_prepare(cfg, x, y, 2)?;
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
        let p = checked_prepare(cfg, x, y, 1)?;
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
        GpMeta::write(
            w,
            prefix,
            (&self.x_norm, &self.hyper),
            [self.alpha_diag, self.y_mean, self.y_std],
            Last::Jitter(self.jitter),
        )
    }

    pub(crate) fn read(
        r: &TensorReader<'_>,
        prefix: &str,
        meta: serde_json::Value,
    ) -> Result<Self, PredictorError> {
        let m: GpMeta = GpMeta::read(r, prefix, meta, Last::Jitter)?;
        let d = m.hyper.length_scales.len();
        m.hyper.check(d)?;
        let z = r.matrix_any_rows(&format!("{prefix}.z"), d)?.transpose();
        let nm = z.ncols();
        let luu = r.matrix(&format!("{prefix}.luu"), nm, nm)?;
        let lb = r.matrix(&format!("{prefix}.lb"), nm, nm)?;
        let c = r.dvector(&format!("{prefix}.c"), nm)?;
        let x_norm = m.read_x_norm(r, prefix)?;
        if !m.targets_ok() {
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
            jitter: m.last.value(),
            luu,
            lb,
            c,
        })
    }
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
            scaled_query(&self.x_norm, &self.hyper.length_scales, state, xq);
            t1.resize(m, 0.0);
            kernel_column(&self.zs, xq, self.hyper.amplitude, t1);
            forward_subst(&self.luu, t1);
            t2.clear();
            t2.extend_from_slice(t1);
            forward_subst(&self.lb, t2);
            let mean = dot(t2, self.c.as_slice());
            let var =
                (self.hyper.amplitude + self.hyper.noise - dot(t1, t1) + dot(t2, t2)).max(0.0);
            estimate(mean, var, self.y_mean, self.y_std)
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
                estimate(mean[j], var, self.y_mean, self.y_std)
            })
            .collect()
    }
}
