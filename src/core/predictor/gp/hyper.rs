//! Hyperparameter search: the log marginal likelihood of the normalised targets with its
//! analytic gradient in log space, maximised by the box-constrained L-BFGS of
//! [`crate::core::optim`] from the initial values and from seeded random restarts.

use nalgebra::{DMatrix, DVector};

use super::dot;
use super::kernel::{scale_cols, sym_kernel, RbfHyper};
use super::GpConfig;
use crate::core::linalg;
use crate::core::optim;
use crate::core::predictor::PredictorError;
use crate::core::rng;

/// Log marginal likelihood (normalised targets) and, if asked, its gradient in log space.
/// One blocked Cholesky per call; the gradient needs `alpha alpha^T - K^-1`, with K^-1 built
/// from the factor by blocked triangular products (lower triangle only).
pub(super) fn lml_and_grad(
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

/// Result of a hyperparameter search.
pub(super) struct HyperFit {
    pub hyper: RbfHyper,
    pub lml: f64,
}

pub(super) fn fit_hyper(
    cfg: &GpConfig,
    x: &DMatrix<f64>,
    y: &DVector<f64>,
    seed: u64,
) -> Result<HyperFit, PredictorError> {
    let d = x.nrows();
    let np = d + 1 + usize::from(cfg.fit_amplitude);
    let search = optim::BoxLbfgs {
        lower: cfg.bounds.0.ln(),
        upper: cfg.bounds.1.ln(),
        max_iter: cfg.max_iter,
        ftol: cfg.ftol,
        gtol: cfg.gtol,
    };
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
        let res = search.minimize(
            |th| {
                lml_and_grad(x, y, th, cfg, true).map(|(l, g)| (-l, g.iter().map(|v| -v).collect()))
            },
            s,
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
