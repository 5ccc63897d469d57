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

use super::{check_xy, meta_from, meta_to, ErrorEstimate, ErrorPredictor, PredictorError};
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
    fast: FastNet,
}

/// Samples per SIMD block of the hot path; M is padded up to a multiple of it.
const LANES: usize = 8;
/// Increment of the counter-based mask stream (SplitMix64's gamma).
const GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// The network in the layout of the hot path: row-major weights (`out x in`), biases, and
/// the dropout constants. Built once in [`McDropout::new`].
#[derive(Debug, Clone, PartialEq)]
struct FastNet {
    /// Row-major weights of every layer.
    w: Vec<Vec<f64>>,
    b: Vec<Vec<f64>>,
    widths: Vec<usize>,
    max_width: usize,
    /// M rounded up to a multiple of [`LANES`].
    padded: usize,
    /// A unit is kept iff its 16-bit draw is below this (keep probability `thr / 65536`).
    thr16: u32,
    inv_keep: f64,
    dropout: bool,
}

impl FastNet {
    fn new(net: &Mlp, samples: usize) -> Self {
        let widths = net.spec().widths();
        let w = net
            .weights()
            .iter()
            .map(|m| {
                let (r, c) = m.shape();
                let mut v = Vec::with_capacity(r * c);
                for o in 0..r {
                    for j in 0..c {
                        v.push(m[(o, j)]);
                    }
                }
                v
            })
            .collect();
        let b = net.biases().iter().map(|v| v.as_slice().to_vec()).collect();
        let p = net.spec().dropout;
        let keep = 1.0 - p;
        FastNet {
            w,
            b,
            max_width: widths.iter().copied().max().unwrap_or(1),
            widths,
            padded: samples.div_ceil(LANES) * LANES,
            thr16: ((keep * 65536.0).round() as u32).min(65536),
            inv_keep: if p > 0.0 { 1.0 / keep } else { 1.0 },
            dropout: p > 0.0,
        }
    }

    /// Whether unit `j` of hidden layer `h` is kept in pass `s` under `key`: the reference
    /// definition of the masks. Bit `g = offset(h) + j * padded + s` of the stream is the
    /// 16-bit lane `g % 4` of `mix64(key + (g / 4) * GAMMA)`, kept iff below `thr16`.
    fn kept(&self, key: u64, h: usize, j: usize, s: usize) -> bool {
        if !self.dropout {
            return true;
        }
        let off: usize = self.widths[1..=h].iter().sum::<usize>() - self.widths[h];
        let g = (off + j) * self.padded + s;
        let w = rng::mix64(key.wrapping_add(((g / 4) as u64).wrapping_mul(GAMMA)));
        (((w >> (16 * (g % 4))) & 0xFFFF) as u32) < self.thr16
    }
}

/// `dst[s] = if kept(s) { v[s] } else { 0 }` for one unit's `padded` lanes, drawing 4 lanes per
/// 64 random bits from counter `ctr` onwards.
#[inline(always)]
fn mask_row(dst: &mut [f64], key: u64, ctr: u64, thr: u32) {
    for (q, quad) in dst.chunks_exact_mut(4).enumerate() {
        let w = rng::mix64(key.wrapping_add((ctr + q as u64).wrapping_mul(GAMMA)));
        for (l, v) in quad.iter_mut().enumerate() {
            let keep = (((w >> (16 * l)) & 0xFFFF) as u32) < thr;
            *v = if keep { *v } else { 0.0 };
        }
    }
}

/// The M outputs (standardised units) into `out` (length `padded`); `buf` holds
/// `2 * max_width * padded` values. No allocation.
#[inline(always)]
fn fast_forward(f: &FastNet, xs: &[f64], key: u64, out: &mut [f64], buf: &mut [f64]) {
    let mp = f.padded;
    let widths = &f.widths;
    let last = f.w.len() - 1;
    let (cur0, nxt0) = buf.split_at_mut(f.max_width * mp);
    let (mut cur, mut nxt) = (cur0, nxt0);
    // layer 0 is shared by all passes: relu(W0 x + b0) / keep, broadcast, then masked
    let w1 = widths[1];
    let w0 = &f.w[0];
    let mut ctr = 0u64;
    for o in 0..w1 {
        let row = &w0[o * widths[0]..(o + 1) * widths[0]];
        let mut z = f.b[0][o];
        for (wv, xv) in row.iter().zip(xs) {
            z += wv * xv;
        }
        let v = if last == 0 {
            z
        } else {
            z.max(0.0) * f.inv_keep
        };
        let dst = &mut cur[o * mp..(o + 1) * mp];
        dst.iter_mut().for_each(|d| *d = v);
        if last > 0 && f.dropout {
            mask_row(dst, key, ctr, f.thr16);
        }
        ctr += (mp / 4) as u64;
    }
    for l in 1..=last {
        let (wi, wo) = (widths[l], widths[l + 1]);
        let w = &f.w[l];
        let b = &f.b[l];
        for o in 0..wo {
            let row = &w[o * wi..(o + 1) * wi];
            for blk in 0..mp / LANES {
                let mut acc = [b[o]; LANES];
                for (j, &wv) in row.iter().enumerate() {
                    let a = &cur[j * mp + blk * LANES..j * mp + (blk + 1) * LANES];
                    for (ac, av) in acc.iter_mut().zip(a) {
                        *ac += wv * av;
                    }
                }
                nxt[o * mp + blk * LANES..o * mp + (blk + 1) * LANES].copy_from_slice(&acc);
            }
            if l < last {
                let dst = &mut nxt[o * mp..(o + 1) * mp];
                for v in dst.iter_mut() {
                    *v = v.max(0.0) * f.inv_keep;
                }
                if f.dropout {
                    mask_row(dst, key, ctr, f.thr16);
                }
                ctr += (mp / 4) as u64;
            }
        }
        std::mem::swap(&mut cur, &mut nxt);
    }
    out[..mp].copy_from_slice(&cur[..mp]);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
// SAFETY: only called after `is_x86_feature_detected!("avx2")`; AVX2 without FMA rounds every
// operation exactly as SSE2 does, so both paths give bit-identical results.
unsafe fn fast_forward_avx2(f: &FastNet, xs: &[f64], key: u64, out: &mut [f64], buf: &mut [f64]) {
    fast_forward(f, xs, key, out, buf)
}

fn run_fast(f: &FastNet, xs: &[f64], key: u64, out: &mut [f64], buf: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            unsafe { fast_forward_avx2(f, xs, key, out, buf) };
            return;
        }
    }
    fast_forward(f, xs, key, out, buf)
}

/// Per-thread buffers of the hot path: grown on the first decision, reused after.
struct Scratch {
    work: Vec<f64>,
    out: Vec<f64>,
    xs: Vec<f64>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = const { RefCell::new(Scratch { work: Vec::new(), out: Vec::new(), xs: Vec::new() }) };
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
        let fast = FastNet::new(&net, samples);
        Ok(McDropout {
            net,
            samples,
            noise_var,
            scale,
            fast,
        })
    }

    /// Trains the network on (x, y) and calibrates sigma on the validation split.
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

    /// The dropout masks the M passes use under `key`, one `width x M` matrix per hidden
    /// layer, entries 0 or 1/keep: the reference for [`Mlp::forward_masked`] in tests.
    pub fn masks(&self, key: u64) -> Vec<DMatrix<f64>> {
        let f = &self.fast;
        let nh = f.widths.len().saturating_sub(2);
        (1..=nh)
            .map(|h| {
                DMatrix::from_fn(f.widths[h], self.samples, |j, s| {
                    if f.kept(key, h, j, s) {
                        f.inv_keep
                    } else {
                        0.0
                    }
                })
            })
            .collect()
    }

    /// The M stochastic outputs for `state` under `key` into `out` (length M), data units.
    /// Exposed for tests and benchmarks; [`ErrorPredictor::predict`] summarises them.
    pub fn sample_outputs(&self, state: &[f64], key: u64, out: &mut [f64]) {
        if state.len() != self.input_dim() || out.len() < self.samples {
            out.iter_mut().for_each(|o| *o = f64::NAN);
            return;
        }
        SCRATCH.with(|cell| {
            let mut guard = cell.borrow_mut();
            let Scratch { work, out: o, xs } = &mut *guard;
            self.sample_std(state, key, work, o, xs);
            let (ym, ys) = (self.net.y_norm().mean[0], self.net.y_norm().scale[0]);
            for (d, v) in out[..self.samples].iter_mut().zip(o.iter()) {
                *d = v * ys + ym;
            }
        })
    }

    /// The M outputs in standardised units into `o[..M]`.
    fn sample_std(
        &self,
        state: &[f64],
        key: u64,
        work: &mut Vec<f64>,
        o: &mut Vec<f64>,
        xs: &mut Vec<f64>,
    ) {
        let f = &self.fast;
        let need = 2 * f.max_width * f.padded;
        if work.len() < need {
            work.resize(need, 0.0);
        }
        if o.len() < f.padded {
            o.resize(f.padded, 0.0);
        }
        if xs.len() < state.len() {
            xs.resize(state.len(), 0.0);
        }
        self.net.x_norm().apply(state, &mut xs[..state.len()]);
        run_fast(f, &xs[..state.len()], key, o, work);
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
            let Scratch { work, out, xs } = &mut *guard;
            self.sample_std(state, key, work, out, xs);
            let m = self.samples;
            let o = &out[..m];
            let mean = o.iter().sum::<f64>() / m as f64;
            let var = o.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (m - 1) as f64;
            let (ym, ys) = (self.net.y_norm().mean[0], self.net.y_norm().scale[0]);
            ErrorEstimate {
                mu: mean * ys + ym,
                sigma: self.scale * (var * ys * ys + self.noise_var).sqrt(),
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
        meta_to(&meta)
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
