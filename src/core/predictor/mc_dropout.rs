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

/// Samples per mask block: M is padded up to a multiple of it (the mask stream's layout).
const LANES: usize = 8;
/// Increment of the counter-based mask stream (SplitMix64's gamma).
const GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// The network in the layout of the hot path, in f32: row-major weights (`out x in`) with the
/// dropout scale `1 / keep` folded into every layer after a dropout layer, biases, and the
/// mask threshold. Built once in [`McDropout::new`].
///
/// Arithmetic: every product-sum is a chain of fused multiply-adds in a fixed order (bias
/// first, then inputs 0, 1, ...), each lane (pass) independent, so the result does not depend
/// on the vector width: the AVX-512 and AVX2+FMA paths and the portable path (whose
/// `f32::mul_add` is the correctly rounded libm `fmaf` where the CPU has no FMA) agree bit for
/// bit, and a replay on another x86-64 machine decides as the run did.
#[derive(Debug, Clone, PartialEq)]
struct FastNet {
    /// Row-major f32 weights of every layer (layers after a dropout layer scaled by 1/keep).
    w: Vec<Vec<f32>>,
    b: Vec<Vec<f32>>,
    widths: Vec<usize>,
    max_width: usize,
    /// M rounded up to a multiple of [`LANES`].
    padded: usize,
    /// A unit is kept iff its 16-bit draw is below this (keep probability `thr / 65536`).
    thr16: u32,
    inv_keep: f64,
    dropout: bool,
    /// Mask words per decision: one 64-bit draw per 4 (unit, pass) lanes of the hidden layers.
    words: usize,
}

impl FastNet {
    fn new(net: &Mlp, samples: usize) -> Self {
        let widths = net.spec().widths();
        let p = net.spec().dropout;
        let keep = 1.0 - p;
        let inv_keep = if p > 0.0 { 1.0 / keep } else { 1.0 };
        let w = net
            .weights()
            .iter()
            .enumerate()
            .map(|(l, m)| {
                let f = if l > 0 { inv_keep } else { 1.0 };
                let (r, c) = m.shape();
                let mut v = Vec::with_capacity(r * c);
                for o in 0..r {
                    for j in 0..c {
                        v.push((m[(o, j)] * f) as f32);
                    }
                }
                v
            })
            .collect();
        let b = net
            .biases()
            .iter()
            .map(|v| v.iter().map(|x| *x as f32).collect())
            .collect();
        let padded = samples.div_ceil(LANES) * LANES;
        let hidden: usize = widths[1..widths.len() - 1].iter().sum();
        FastNet {
            w,
            b,
            max_width: widths.iter().copied().max().unwrap_or(1),
            widths,
            padded,
            thr16: ((keep * 65536.0).round() as u32).min(65536),
            inv_keep,
            dropout: p > 0.0,
            words: hidden * padded / 4,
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

/// The 16-bit mask draws of one decision, `lanes[g]` for stream position `g` (see
/// [`FastNet::kept`]): all words first, in one loop the compiler vectorises (AVX-512DQ has a
/// 64-bit lane multiply), then split into lanes.
#[inline(always)]
fn draw_lanes(key: u64, words: &mut [u64], lanes: &mut [u16]) {
    for (q, w) in words.iter_mut().enumerate() {
        *w = rng::mix64(key.wrapping_add((q as u64).wrapping_mul(GAMMA)));
    }
    for (quad, w) in lanes.chunks_exact_mut(4).zip(words.iter()) {
        quad[0] = *w as u16;
        quad[1] = (*w >> 16) as u16;
        quad[2] = (*w >> 32) as u16;
        quad[3] = (*w >> 48) as u16;
    }
}

/// One output unit of a layer on `B` passes: `bias + sum_j row[j] * a[j][..]`, a fused
/// multiply-add chain per pass (`a` is `wi` rows of stride `mp`, starting at the block).
#[inline(always)]
fn unit_block<const B: usize>(row: &[f32], bias: f32, a: &[f32], mp: usize) -> [f32; B] {
    let mut acc = [bias; B];
    for (j, &wv) in row.iter().enumerate() {
        for (ac, av) in acc.iter_mut().zip(&a[j * mp..j * mp + B]) {
            *ac = wv.mul_add(*av, *ac);
        }
    }
    acc
}

/// `max(v, 0)` as `maxps(v, 0)` computes it (NaN and -0 give +0), so that the portable and
/// the SIMD paths agree bit for bit.
#[inline(always)]
fn relu(v: f32) -> f32 {
    if v > 0.0 {
        v
    } else {
        0.0
    }
}

/// `dst[t] = relu(v[t])` where lane `t` is kept, else 0.
#[inline(always)]
fn relu_mask<const B: usize>(dst: &mut [f32], v: &[f32; B], lanes: &[u16], thr: u32) {
    for ((d, vt), l) in dst[..B].iter_mut().zip(v).zip(&lanes[..B]) {
        let r = relu(*vt);
        *d = if (*l as u32) < thr { r } else { 0.0 };
    }
}

/// The M outputs (standardised units) into `out` (length `padded`); `buf` holds
/// `2 * max_width * padded` values, `words` / `lanes` the mask stream. No allocation.
#[inline(always)]
fn fast_forward(
    f: &FastNet,
    xs: &[f32],
    key: u64,
    out: &mut [f32],
    buf: &mut [f32],
    words: &mut [u64],
    lanes: &mut [u16],
) {
    let mp = f.padded;
    let widths = &f.widths;
    let last = f.w.len() - 1;
    let thr = if f.dropout { f.thr16 } else { u32::MAX };
    if f.dropout {
        draw_lanes(key, &mut words[..f.words], &mut lanes[..4 * f.words]);
    } else {
        lanes[..4 * f.words].iter_mut().for_each(|l| *l = 0);
    }
    let (cur0, nxt0) = buf.split_at_mut(f.max_width * mp);
    let (mut cur, mut nxt) = (cur0, nxt0);
    // layer 0 is shared by all passes: relu(W0 x + b0), broadcast, then masked
    let w1 = widths[1];
    let w0 = &f.w[0];
    for o in 0..w1 {
        let row = &w0[o * widths[0]..(o + 1) * widths[0]];
        let mut z = f.b[0][o];
        for (wv, xv) in row.iter().zip(xs) {
            z = wv.mul_add(*xv, z);
        }
        let dst = &mut cur[o * mp..(o + 1) * mp];
        if last == 0 {
            dst.iter_mut().for_each(|d| *d = z);
        } else {
            let r = relu(z);
            let ln = &lanes[o * mp..(o + 1) * mp];
            for (d, l) in dst.iter_mut().zip(ln) {
                *d = if (*l as u32) < thr { r } else { 0.0 };
            }
        }
    }
    let mut unit = w1; // stream offset (in units) of the next hidden layer's masks
    for l in 1..=last {
        let (wi, wo) = (widths[l], widths[l + 1]);
        let w = &f.w[l];
        let b = &f.b[l];
        for o in 0..wo {
            let row = &w[o * wi..(o + 1) * wi];
            let mut s0 = 0;
            while s0 < mp {
                let dst = &mut nxt[o * mp + s0..];
                let ln = if l < last {
                    &lanes[(unit + o) * mp + s0..]
                } else {
                    &[]
                };
                if mp - s0 >= 16 {
                    let v = unit_block::<16>(row, b[o], &cur[s0..], mp);
                    if l < last {
                        relu_mask(dst, &v, ln, thr);
                    } else {
                        dst[..16].copy_from_slice(&v);
                    }
                    s0 += 16;
                } else {
                    let v = unit_block::<LANES>(row, b[o], &cur[s0..], mp);
                    if l < last {
                        relu_mask(dst, &v, ln, thr);
                    } else {
                        dst[..LANES].copy_from_slice(&v);
                    }
                    s0 += LANES;
                }
            }
        }
        if l < last {
            unit += wo;
        }
        std::mem::swap(&mut cur, &mut nxt);
    }
    out[..mp].copy_from_slice(&cur[..mp]);
}

/// Which instruction set runs the hot path. All give bit-identical results (see [`FastNet`]).
#[doc(hidden)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// The best the CPU has (AVX-512, else AVX2 + FMA, else portable).
    Auto,
    Portable,
    Avx2Fma,
    Avx512,
}

impl Kernel {
    /// Whether this CPU can run the kernel.
    pub fn available(self) -> bool {
        match self {
            Kernel::Auto | Kernel::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2Fma => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => {
                std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512dq")
                    && std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    fn resolve(self) -> Kernel {
        match self {
            Kernel::Auto if Kernel::Avx512.available() => Kernel::Avx512,
            Kernel::Auto if Kernel::Avx2Fma.available() => Kernel::Avx2Fma,
            Kernel::Auto => Kernel::Portable,
            k if k.available() => k,
            _ => Kernel::Portable,
        }
    }
}

/// The AVX2 + FMA hot path with explicit intrinsics: 8 passes per register, four registers per
/// output unit (32 passes) sharing one broadcast weight, masks as compare results ANDed in.
/// Same operations in the same order as [`fast_forward`] (fused multiply-add chains from the
/// bias, `maxps(v, 0)`, dropped lanes +0), so the same bits.
#[cfg(target_arch = "x86_64")]
mod simd {
    use super::{draw_lanes, relu, FastNet};
    use std::arch::x86_64::*;

    /// Kept-lane mask of the 8 draws at `l`: all ones iff draw < thr.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn keep_mask(l: *const u16, thr: __m256i) -> __m256 {
        let d = _mm256_cvtepu16_epi32(_mm_loadu_si128(l as *const __m128i));
        _mm256_castsi256_ps(_mm256_cmpgt_epi32(thr, d))
    }

    /// Stores an output block: relu and mask for a hidden layer, as is for the output layer.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn finish(dst: *mut f32, acc: __m256, hidden: bool, l: *const u16, thr: __m256i) {
        if hidden {
            let r = _mm256_max_ps(acc, _mm256_setzero_ps());
            _mm256_storeu_ps(dst, _mm256_and_ps(r, keep_mask(l, thr)));
        } else {
            _mm256_storeu_ps(dst, acc);
        }
    }

    /// # Safety
    /// The CPU has AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(super) unsafe fn forward(
        f: &FastNet,
        xs: &[f32],
        key: u64,
        out: &mut [f32],
        buf: &mut [f32],
        words: &mut [u64],
        lanes: &mut [u16],
    ) {
        let mp = f.padded;
        let nb = mp / 8;
        let widths = &f.widths;
        let last = f.w.len() - 1;
        // the bounds every pointer below stays within
        assert!(mp.is_multiple_of(8) && xs.len() >= widths[0] && out.len() >= mp);
        assert!(buf.len() >= 2 * f.max_width * mp && words.len() >= f.words);
        assert!(lanes.len() >= 4 * f.words);
        if f.dropout {
            draw_lanes(key, &mut words[..f.words], &mut lanes[..4 * f.words]);
        } else {
            lanes[..4 * f.words].iter_mut().for_each(|l| *l = 0);
        }
        let thr = if f.dropout { f.thr16 } else { i32::MAX as u32 };
        let thrv = _mm256_set1_epi32(thr as i32);
        let lp = lanes.as_ptr();
        let (cur0, nxt0) = buf.split_at_mut(f.max_width * mp);
        let (mut cur, mut nxt) = (cur0, nxt0);
        let w1 = widths[1];
        let w0 = &f.w[0];
        for o in 0..w1 {
            let row = &w0[o * widths[0]..(o + 1) * widths[0]];
            let mut z = f.b[0][o];
            for (wv, xv) in row.iter().zip(xs) {
                z = wv.mul_add(*xv, z);
            }
            let dst = cur[o * mp..(o + 1) * mp].as_mut_ptr();
            if last == 0 {
                for c in 0..nb {
                    _mm256_storeu_ps(dst.add(8 * c), _mm256_set1_ps(z));
                }
            } else {
                let r = _mm256_set1_ps(relu(z));
                for c in 0..nb {
                    let m = keep_mask(lp.add(o * mp + 8 * c), thrv);
                    _mm256_storeu_ps(dst.add(8 * c), _mm256_and_ps(r, m));
                }
            }
        }
        let mut unit = w1;
        for l in 1..=last {
            let (wi, wo) = (widths[l], widths[l + 1]);
            let hidden = l < last;
            let w = &f.w[l];
            let b = &f.b[l];
            let a = cur.as_ptr();
            for o in 0..wo {
                let row = &w[o * wi..(o + 1) * wi];
                let dst = nxt[o * mp..(o + 1) * mp].as_mut_ptr();
                // hidden-layer lanes of this unit; unused (never read) for the output layer
                let ln = if hidden { lp.add((unit + o) * mp) } else { lp };
                let bias = _mm256_set1_ps(b[o]);
                let mut c = 0;
                while c + 4 <= nb {
                    let (mut a0, mut a1, mut a2, mut a3) = (bias, bias, bias, bias);
                    for (j, &wv) in row.iter().enumerate() {
                        let wv = _mm256_set1_ps(wv);
                        let p = a.add(j * mp + 8 * c);
                        a0 = _mm256_fmadd_ps(wv, _mm256_loadu_ps(p), a0);
                        a1 = _mm256_fmadd_ps(wv, _mm256_loadu_ps(p.add(8)), a1);
                        a2 = _mm256_fmadd_ps(wv, _mm256_loadu_ps(p.add(16)), a2);
                        a3 = _mm256_fmadd_ps(wv, _mm256_loadu_ps(p.add(24)), a3);
                    }
                    finish(dst.add(8 * c), a0, hidden, ln.add(8 * c), thrv);
                    finish(dst.add(8 * c + 8), a1, hidden, ln.add(8 * c + 8), thrv);
                    finish(dst.add(8 * c + 16), a2, hidden, ln.add(8 * c + 16), thrv);
                    finish(dst.add(8 * c + 24), a3, hidden, ln.add(8 * c + 24), thrv);
                    c += 4;
                }
                while c < nb {
                    let mut acc = bias;
                    for (j, &wv) in row.iter().enumerate() {
                        let p = a.add(j * mp + 8 * c);
                        acc = _mm256_fmadd_ps(_mm256_set1_ps(wv), _mm256_loadu_ps(p), acc);
                    }
                    finish(dst.add(8 * c), acc, hidden, ln.add(8 * c), thrv);
                    c += 1;
                }
            }
            if hidden {
                unit += wo;
            }
            std::mem::swap(&mut cur, &mut nxt);
        }
        out[..mp].copy_from_slice(&cur[..mp]);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
// SAFETY (for callers): only called after `Kernel::Avx2Fma.available()`.
unsafe fn fast_forward_avx2(
    f: &FastNet,
    xs: &[f32],
    key: u64,
    out: &mut [f32],
    buf: &mut [f32],
    words: &mut [u64],
    lanes: &mut [u16],
) {
    simd::forward(f, xs, key, out, buf, words, lanes)
}

/// The same code with AVX-512 enabled, meant to let the mask words' 64-bit multiplies use
/// `vpmullq`. As compiled now `simd::forward` is not inlined here (perf shows the call), so
/// this path runs the AVX2 body: same bits, same speed; inlining it is the next step.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx2,fma")]
// SAFETY (for callers): only called after `Kernel::Avx512.available()`.
unsafe fn fast_forward_avx512(
    f: &FastNet,
    xs: &[f32],
    key: u64,
    out: &mut [f32],
    buf: &mut [f32],
    words: &mut [u64],
    lanes: &mut [u16],
) {
    simd::forward(f, xs, key, out, buf, words, lanes)
}

#[allow(clippy::too_many_arguments)]
fn run_fast(
    kernel: Kernel,
    f: &FastNet,
    xs: &[f32],
    key: u64,
    out: &mut [f32],
    buf: &mut [f32],
    words: &mut [u64],
    lanes: &mut [u16],
) {
    match kernel.resolve() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `resolve` returns Avx512 only where the CPU has those features.
        Kernel::Avx512 => unsafe { fast_forward_avx512(f, xs, key, out, buf, words, lanes) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `resolve` returns Avx2Fma only where the CPU has AVX2 and FMA.
        Kernel::Avx2Fma => unsafe { fast_forward_avx2(f, xs, key, out, buf, words, lanes) },
        _ => fast_forward(f, xs, key, out, buf, words, lanes),
    }
}

/// Per-thread buffers of the hot path: grown on the first decision, reused after.
struct Scratch {
    work: Vec<f32>,
    out: Vec<f32>,
    xs: Vec<f64>,
    xs32: Vec<f32>,
    words: Vec<u64>,
    lanes: Vec<u16>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = const {
        RefCell::new(Scratch {
            work: Vec::new(),
            out: Vec::new(),
            xs: Vec::new(),
            xs32: Vec::new(),
            words: Vec::new(),
            lanes: Vec::new(),
        })
    };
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
        self.sample_outputs_with(Kernel::Auto, state, key, out)
    }

    /// [`McDropout::sample_outputs`] on a given kernel (tests: every kernel gives the same
    /// bits).
    #[doc(hidden)]
    pub fn sample_outputs_with(&self, kernel: Kernel, state: &[f64], key: u64, out: &mut [f64]) {
        if state.len() != self.input_dim() || out.len() < self.samples {
            out.iter_mut().for_each(|o| *o = f64::NAN);
            return;
        }
        SCRATCH.with(|cell| {
            let mut guard = cell.borrow_mut();
            self.sample_std(kernel, state, key, &mut guard);
            let (ym, ys) = (self.net.y_norm().mean[0], self.net.y_norm().scale[0]);
            for (d, v) in out[..self.samples].iter_mut().zip(guard.out.iter()) {
                *d = f64::from(*v) * ys + ym;
            }
        })
    }

    /// The M outputs in standardised units into `sc.out[..M]`.
    fn sample_std(&self, kernel: Kernel, state: &[f64], key: u64, sc: &mut Scratch) {
        let f = &self.fast;
        let need = 2 * f.max_width * f.padded;
        if sc.work.len() < need {
            sc.work.resize(need, 0.0);
        }
        if sc.out.len() < f.padded {
            sc.out.resize(f.padded, 0.0);
        }
        if sc.words.len() < f.words {
            sc.words.resize(f.words, 0);
            sc.lanes.resize(4 * f.words, 0);
        }
        let d = state.len();
        if sc.xs.len() < d {
            sc.xs.resize(d, 0.0);
            sc.xs32.resize(d, 0.0);
        }
        self.net.x_norm().apply(state, &mut sc.xs[..d]);
        for (s, v) in sc.xs32.iter_mut().zip(&sc.xs[..d]) {
            *s = *v as f32;
        }
        run_fast(
            kernel,
            f,
            &sc.xs32[..d],
            key,
            &mut sc.out,
            &mut sc.work,
            &mut sc.words,
            &mut sc.lanes,
        );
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
            self.sample_std(Kernel::Auto, state, key, &mut guard);
            let m = self.samples;
            let o = &guard.out[..m];
            let mean = o.iter().map(|v| f64::from(*v)).sum::<f64>() / m as f64;
            let var = o
                .iter()
                .map(|v| (f64::from(*v) - mean) * (f64::from(*v) - mean))
                .sum::<f64>()
                / (m - 1) as f64;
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
