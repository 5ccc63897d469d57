//! MC dropout (Gal & Ghahramani): dropout stays on at prediction; the M stochastic passes of a
//! decision are the M columns of one batched product per layer. The first layer's output is
//! shared by all M passes (dropout acts after each hidden activation), so it is computed once.
//! Masks come from a generator seeded by the decision key: the same key, the same estimate.
//!
//! sigma = scale * sqrt(sample variance of the M outputs + noise_var), calibrated on the
//! validation split by [`Calibration`]: `none` (scale 1, noise 0: the raw MC spread, as in the
//! paper), `noise` (a constant noise variance, the residual variance not explained by the MC
//! spread: Gal & Ghahramani's model-precision term; homoscedastic) or `scale` (default: the
//! smallest scale >= 1 such that `mu + 2 sigma` covers 97.7 % of the validation targets, the
//! normal rate; keeps the MC spread's shape).

use std::cell::RefCell;

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::{check_xy, meta_from, ErrorEstimate, ErrorPredictor, PredictorError};
use crate::core::nn::{Loss, Mlp, MlpMeta, MlpSpec, TrainConfig};
use crate::core::rng;
use crate::core::tensors::{TensorReader, TensorWriter};

/// Settings of [`McDropout`]; the defaults are the paper's Reacher settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct McDropoutConfig {
    pub hidden: Vec<usize>,
    pub dropout: f64,
    /// M, the number of stochastic passes per prediction.
    pub samples: usize,
    pub train: TrainConfig,
    pub calibration: Calibration,
}

/// How sigma is calibrated on held-out data (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Calibration {
    None,
    Noise,
    Scale,
}

/// The calibration of `sigma` given held-out targets and raw estimates: (noise_var, scale).
pub(crate) fn calibrate(how: Calibration, y: &[f64], est: &[(f64, f64)]) -> (f64, f64) {
    match how {
        Calibration::None => (0.0, 1.0),
        Calibration::Noise => {
            let n = y.len().max(1) as f64;
            let se: f64 = y.iter().zip(est).map(|(y, e)| (y - e.0).powi(2)).sum();
            let mv: f64 = est.iter().map(|e| e.1 * e.1).sum();
            (((se - mv) / n).max(0.0), 1.0)
        }
        Calibration::Scale => {
            let mut z: Vec<f64> = y
                .iter()
                .zip(est)
                .map(|(y, e)| {
                    if e.1 > 0.0 {
                        (y - e.0) / (2.0 * e.1)
                    } else if *y > e.0 {
                        f64::INFINITY
                    } else {
                        0.0
                    }
                })
                .collect();
            z.sort_by(|a, b| a.total_cmp(b));
            let q = z[((0.977 * z.len() as f64).ceil() as usize).clamp(1, z.len()) - 1];
            (0.0, if q.is_finite() { q.max(1.0) } else { 1.0 })
        }
    }
}

impl Default for McDropoutConfig {
    fn default() -> Self {
        McDropoutConfig {
            hidden: vec![16, 16],
            dropout: 0.2,
            samples: 32,
            train: TrainConfig {
                l2: 0.01,
                ..TrainConfig::default()
            },
            calibration: Calibration::Scale,
        }
    }
}

#[derive(Serialize, Deserialize)]
struct McMeta {
    net: MlpMeta,
    samples: usize,
}

/// An MC-dropout error predictor.
#[derive(Debug, Clone, PartialEq)]
pub struct McDropout {
    net: Mlp,
    samples: usize,
    noise_var: f64,
    scale: f64,
    keep_thr: u64,
    widths: Vec<usize>,
    max_width: usize,
}

/// Per-thread buffers of the hot path: grown on the first decision, reused after.
struct Scratch {
    work: Vec<f64>,
    out: Vec<f64>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = const { RefCell::new(Scratch { work: Vec::new(), out: Vec::new() }) };
}

impl McDropout {
    pub fn new(
        net: Mlp,
        samples: usize,
        noise_var: f64,
        scale: f64,
    ) -> Result<Self, PredictorError> {
        if !(scale >= 1.0 && scale.is_finite()) {
            return Err(PredictorError::Config(format!("scale {scale}")));
        }
        if net.output_dim() != 1 || net.loss() != Loss::Mse {
            return Err(PredictorError::Config(
                "MC dropout needs a one-output regression net".into(),
            ));
        }
        if samples < 2 {
            return Err(PredictorError::Config(format!(
                "samples = {samples}, need >= 2"
            )));
        }
        if !(noise_var >= 0.0 && noise_var.is_finite()) {
            return Err(PredictorError::Config(format!("noise_var {noise_var}")));
        }
        let keep = 1.0 - net.spec().dropout;
        let widths = net.spec().widths();
        let max_width = widths.iter().copied().max().unwrap_or(1);
        Ok(McDropout {
            keep_thr: (keep * 4_294_967_296.0) as u64,
            net,
            samples,
            noise_var,
            scale,
            widths,
            max_width,
        })
    }

    /// Trains the network on (x, y) and calibrates the noise term on the validation split.
    pub fn fit(
        cfg: &McDropoutConfig,
        x: &DMatrix<f64>,
        y: &[f64],
        seed: u64,
    ) -> Result<Self, PredictorError> {
        check_xy(x, y, 2)?;
        let spec = MlpSpec::new(x.nrows(), &cfg.hidden, 1, cfg.dropout);
        let mut net = Mlp::new(spec, Loss::Mse, seed)?;
        let ym = DMatrix::from_row_slice(1, y.len(), y);
        let rep = net.fit(x, &ym, &cfg.train, seed)?;
        let mut p = McDropout::new(net, cfg.samples, 0.0, 1.0)?;
        if cfg.calibration != Calibration::None {
            let idx: Vec<usize> = if rep.val_indices.len() >= 5 {
                rep.val_indices.clone()
            } else {
                (0..y.len()).collect()
            };
            let key = rng::derive(seed, 0xCA1);
            let mut s = vec![0.0; x.nrows()];
            let mut est = Vec::with_capacity(idx.len());
            for &i in &idx {
                s.copy_from_slice(x.column(i).as_slice());
                let e = p.predict(&s, rng::derive(key, i as u64));
                est.push((e.mu, e.sigma));
            }
            let yv: Vec<f64> = idx.iter().map(|&i| y[i]).collect();
            (p.noise_var, p.scale) = calibrate(cfg.calibration, &yv, &est);
        }
        Ok(p)
    }

    pub fn net(&self) -> &Mlp {
        &self.net
    }
    pub fn samples(&self) -> usize {
        self.samples
    }
    pub fn noise_var(&self) -> f64 {
        self.noise_var
    }
    pub fn sigma_scale(&self) -> f64 {
        self.scale
    }

    /// The M stochastic outputs for `state` under `key` into `out` (length M), data units.
    /// Exposed for tests and benchmarks; [`ErrorPredictor::predict`] summarises them.
    pub fn sample_outputs(&self, state: &[f64], key: u64, out: &mut [f64]) {
        SCRATCH.with(|cell| {
            let mut guard = cell.borrow_mut();
            self.sample_into(state, key, out, &mut guard.work);
        })
    }

    fn sample_into(&self, state: &[f64], key: u64, out: &mut [f64], scratch: &mut Vec<f64>) {
        let m = self.samples;
        let ws = self.net.weights();
        let bs = self.net.biases();
        let widths = &self.widths;
        let maxw = self.max_width;
        if state.len() != widths[0] || out.len() < m {
            out.iter_mut().for_each(|o| *o = f64::NAN);
            return;
        }
        let need = widths[0] + maxw + 2 * maxw * m;
        if scratch.len() < need {
            scratch.resize(need, 0.0);
        }
        let (xs, rest) = scratch.split_at_mut(widths[0]);
        let (h0, rest) = rest.split_at_mut(maxw);
        let (buf_a, buf_b) = rest.split_at_mut(maxw * m);
        self.net.x_norm().apply(state, xs);
        let last = ws.len() - 1;
        let ym = self.net.y_norm().mean[0];
        let ys = self.net.y_norm().scale[0];
        if last == 0 {
            // no hidden layer: no dropout, all passes agree
            let w = ws[0].as_slice();
            let mut z = bs[0][0];
            for j in 0..xs.len() {
                z += w[j] * xs[j];
            }
            out.iter_mut().for_each(|o| *o = z * ys + ym);
            return;
        }
        // layer 0, shared by all passes
        let w0 = ws[0].as_slice();
        let w1n = widths[1];
        h0[..w1n].copy_from_slice(bs[0].as_slice());
        for (j, &xj) in xs.iter().enumerate() {
            let col = &w0[j * w1n..(j + 1) * w1n];
            for o in 0..w1n {
                h0[o] += xj * col[o];
            }
        }
        let mut r = rng::rng_from_key(key);
        let inv_keep = 1.0 / (1.0 - self.net.spec().dropout);
        let thr = self.keep_thr;
        let dropout = self.net.spec().dropout > 0.0;
        // A = relu(h0) masked, one column per pass
        fill_masked(
            &mut buf_a[..w1n * m],
            &h0[..w1n],
            w1n,
            m,
            dropout,
            thr,
            inv_keep,
            &mut r,
        );
        let (mut cur, mut nxt) = (buf_a, buf_b);
        for l in 1..=last {
            let wi = widths[l];
            let wo = widths[l + 1];
            let w = ws[l].as_slice();
            let b = bs[l].as_slice();
            for s in 0..m {
                let a = &cur[s * wi..(s + 1) * wi];
                let z = &mut nxt[s * wo..(s + 1) * wo];
                z.copy_from_slice(b);
                // no skipping of zero activations: with random dropout masks the branch
                // mispredicts more than the multiply-adds it saves
                for (j, &aj) in a.iter().enumerate() {
                    let col = &w[j * wo..(j + 1) * wo];
                    for (zo, wv) in z.iter_mut().zip(col) {
                        *zo += aj * wv;
                    }
                }
            }
            if l < last {
                mask_relu(&mut nxt[..wo * m], dropout, thr, inv_keep, &mut r);
            }
            std::mem::swap(&mut cur, &mut nxt);
        }
        for s in 0..m {
            out[s] = cur[s] * ys + ym;
        }
    }
}

/// Columns of `dst` (`w x m`) = relu(h) * mask.
#[allow(clippy::too_many_arguments)]
#[inline]
fn fill_masked(
    dst: &mut [f64],
    h: &[f64],
    w: usize,
    m: usize,
    dropout: bool,
    thr: u64,
    inv_keep: f64,
    r: &mut rng::CoreRng,
) {
    for s in 0..m {
        dst[s * w..(s + 1) * w].copy_from_slice(h);
    }
    mask_relu(dst, dropout, thr, inv_keep, r);
    let _ = w;
}

/// In place: v = relu(v) * mask, mask in {0, 1/keep}, two 32-bit draws per 64 random bits.
#[inline]
fn mask_relu(v: &mut [f64], dropout: bool, thr: u64, inv_keep: f64, r: &mut rng::CoreRng) {
    if !dropout {
        v.iter_mut().for_each(|x| *x = x.max(0.0));
        return;
    }
    let mut chunks = v.chunks_exact_mut(2);
    for pair in &mut chunks {
        let bits = rng::bits(r);
        let k0 = if (bits & 0xFFFF_FFFF) < thr {
            inv_keep
        } else {
            0.0
        };
        let k1 = if (bits >> 32) < thr { inv_keep } else { 0.0 };
        pair[0] = pair[0].max(0.0) * k0;
        pair[1] = pair[1].max(0.0) * k1;
    }
    for x in chunks.into_remainder() {
        let bits = rng::bits(r);
        *x = x.max(0.0)
            * if (bits & 0xFFFF_FFFF) < thr {
                inv_keep
            } else {
                0.0
            };
    }
}

impl ErrorPredictor for McDropout {
    fn input_dim(&self) -> usize {
        self.net.input_dim()
    }

    fn predict(&self, state: &[f64], key: u64) -> ErrorEstimate {
        if state.len() != self.input_dim() {
            return ErrorEstimate::NAN;
        }
        SCRATCH.with(|cell| {
            let mut guard = cell.borrow_mut();
            let Scratch { work, out } = &mut *guard;
            let m = self.samples;
            if out.len() < m {
                out.resize(m, 0.0);
            }
            self.sample_into(state, key, &mut out[..m], work);
            let mean = out[..m].iter().sum::<f64>() / m as f64;
            let var = out[..m]
                .iter()
                .map(|v| (v - mean) * (v - mean))
                .sum::<f64>()
                / (m - 1) as f64;
            ErrorEstimate {
                mu: mean,
                sigma: (var + self.noise_var).sqrt(),
            }
        })
    }
}

impl McDropout {
    pub(crate) fn write(&self, w: &mut TensorWriter, prefix: &str) -> serde_json::Value {
        w.put_vec(
            &format!("{prefix}.calibration"),
            &[self.noise_var, self.scale],
        );
        let meta = McMeta {
            net: self.net.write(w, prefix),
            samples: self.samples,
        };
        serde_json::to_value(meta).unwrap_or(serde_json::Value::Null)
    }

    pub(crate) fn read(
        r: &TensorReader<'_>,
        prefix: &str,
        meta: serde_json::Value,
    ) -> Result<Self, PredictorError> {
        let meta: McMeta = meta_from(meta)?;
        let net = Mlp::read(r, prefix, &meta.net)?;
        let c = r.vec(&format!("{prefix}.calibration"), 2)?;
        McDropout::new(net, meta.samples, c[0], c[1])
    }
}
