//! The dense product the MLP's training runs on: `z = init + w a` for small column-major
//! matrices (widths 1-64, minibatches of 64), register-blocked, with a fixed summation order.
//!
//! nalgebra's `gemm` hands these shapes to matrixmultiply, whose packing and dispatch cost
//! more than the few thousand multiply-adds of a layer (measured: 60 % of a retrain in
//! `Mlp::forward_ws` / `backward_ws`, 9 % in matrixmultiply's kernel). Here each entry is
//!
//! ```text
//! z[r, c] = (((init[r] + w[r, 0] a[0, c]) + w[r, 1] a[1, c]) + ...) + w[r, k-1] a[k-1, c]
//! ```
//!
//! in that order, a multiply then an add (never fused), whatever the blocking, so the
//! portable, AVX2 and AVX-512 builds of the same body give the same bits, and a retrain is
//! reproducible on any x86-64 machine (`tests::every_build_gives_the_definitions_bits`,
//! `nn`'s `portable_and_vector_training_give_the_same_network`). The vector lanes run across
//! rows `r` (independent sums), eight rows by four columns per block.

/// Rows per register block (one AVX-512 register of f64, two AVX2 ones).
const R: usize = 8;
/// Columns per register block.
const C: usize = 4;

/// Where `a`'s entry `(i, c)` lies: `a[i * row_step + c * col_step]`.
#[derive(Debug, Clone, Copy)]
struct Layout {
    row_step: usize,
    col_step: usize,
}

/// `z (m x n) = init + w (m x k) * a (k x n)`, all column-major; `init` is a per-row offset
/// (a bias, length `m`), `None` for zero. Each entry summed in the order of the module docs.
///
/// Panics if a slice is shorter than its shape (a programming error: the callers size them
/// from the network's own widths).
pub fn gemm(
    m: usize,
    k: usize,
    n: usize,
    w: &[f64],
    a: &[f64],
    init: Option<&[f64]>,
    z: &mut [f64],
) {
    let lay = Layout {
        row_step: 1,
        col_step: k,
    };
    dispatch(m, k, n, w, a, lay, init, z);
}

/// As [`gemm`] with `a` given as its transpose: `at` is `n x k` column-major (so
/// `z = init + w at^T`, e.g. a weight gradient `delta x^T` without copying `x^T`).
pub fn gemm_at(
    m: usize,
    k: usize,
    n: usize,
    w: &[f64],
    at: &[f64],
    init: Option<&[f64]>,
    z: &mut [f64],
) {
    let lay = Layout {
        row_step: n,
        col_step: 1,
    };
    dispatch(m, k, n, w, at, lay, init, z);
}

#[allow(clippy::too_many_arguments)]
fn dispatch(
    m: usize,
    k: usize,
    n: usize,
    w: &[f64],
    a: &[f64],
    lay: Layout,
    init: Option<&[f64]>,
    z: &mut [f64],
) {
    #[cfg(target_arch = "x86_64")]
    {
        if !FORCE_PORTABLE.with(|f| f.get()) {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F (checked just above).
                unsafe { gemm_avx512(m, k, n, w, a, lay, init, z) };
                return;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2 (checked just above).
                unsafe { gemm_avx2(m, k, n, w, a, lay, init, z) };
                return;
            }
        }
    }
    gemm_body(m, k, n, w, a, lay, init, z);
}

thread_local! {
    /// Tests: run this thread's products on the portable build.
    static FORCE_PORTABLE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f` with this thread's products on the portable build (no vector extensions), for
/// tests that compare it with the dispatched one. Returns what `f` returns.
pub fn with_portable<T>(f: impl FnOnce() -> T) -> T {
    let before = FORCE_PORTABLE.with(|p| p.replace(true));
    let out = f();
    FORCE_PORTABLE.with(|p| p.set(before));
    out
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_avx2(
    m: usize,
    k: usize,
    n: usize,
    w: &[f64],
    a: &[f64],
    lay: Layout,
    init: Option<&[f64]>,
    z: &mut [f64],
) {
    gemm_body(m, k, n, w, a, lay, init, z);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_avx512(
    m: usize,
    k: usize,
    n: usize,
    w: &[f64],
    a: &[f64],
    lay: Layout,
    init: Option<&[f64]>,
    z: &mut [f64],
) {
    gemm_body(m, k, n, w, a, lay, init, z);
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn gemm_body(
    m: usize,
    k: usize,
    n: usize,
    w: &[f64],
    a: &[f64],
    lay: Layout,
    init: Option<&[f64]>,
    z: &mut [f64],
) {
    if m == 0 || n == 0 {
        return;
    }
    let w = &w[..m * k];
    let z = &mut z[..m * n];
    let at = |i: usize, c: usize| a[i * lay.row_step + c * lay.col_step];
    let zero = [0.0f64; R];
    let rblocks = m / R;
    let mut c0 = 0;
    while c0 + C <= n {
        for rb in 0..rblocks {
            let r0 = rb * R;
            let start: &[f64] = match init {
                Some(b) => &b[r0..r0 + R],
                None => &zero,
            };
            let mut acc = [[0.0f64; R]; C];
            for row in acc.iter_mut() {
                row.copy_from_slice(&start[..R]);
            }
            for (i, wcol) in w.chunks_exact(m).enumerate() {
                let wv = &wcol[r0..r0 + R];
                for (c, row) in acc.iter_mut().enumerate() {
                    let s = at(i, c0 + c);
                    for t in 0..R {
                        row[t] += wv[t] * s;
                    }
                }
            }
            for (c, row) in acc.iter().enumerate() {
                z[(c0 + c) * m + r0..(c0 + c) * m + r0 + R].copy_from_slice(row);
            }
        }
        for r in rblocks * R..m {
            for c in c0..c0 + C {
                z[c * m + r] = dot_row(w, m, r, |i| at(i, c), init);
            }
        }
        c0 += C;
    }
    for c in c0..n {
        for rb in 0..rblocks {
            let r0 = rb * R;
            let mut acc = [0.0f64; R];
            match init {
                Some(b) => acc.copy_from_slice(&b[r0..r0 + R]),
                None => acc.copy_from_slice(&zero),
            }
            for (i, wcol) in w.chunks_exact(m).enumerate() {
                let wv = &wcol[r0..r0 + R];
                let s = at(i, c);
                for t in 0..R {
                    acc[t] += wv[t] * s;
                }
            }
            z[c * m + r0..c * m + r0 + R].copy_from_slice(&acc);
        }
        for r in rblocks * R..m {
            z[c * m + r] = dot_row(w, m, r, |i| at(i, c), init);
        }
    }
}

/// One entry the long way: `init[r] + sum_i w[r, i] a(i)` in order.
#[inline(always)]
fn dot_row(w: &[f64], m: usize, r: usize, a: impl Fn(usize) -> f64, init: Option<&[f64]>) -> f64 {
    let mut s = init.map_or(0.0, |b| b[r]);
    for (i, wcol) in w.chunks_exact(m).enumerate() {
        s += wcol[r] * a(i);
    }
    s
}

/// `dst (cols x rows) = src (rows x cols)^T`, both column-major.
pub fn transpose(rows: usize, cols: usize, src: &[f64], dst: &mut [f64]) {
    let src = &src[..rows * cols];
    let dst = &mut dst[..rows * cols];
    for (c, col) in src.chunks_exact(rows).enumerate() {
        for (r, &v) in col.iter().enumerate() {
            dst[r * cols + c] = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::rng;

    /// The definition, one entry at a time.
    fn naive(m: usize, k: usize, n: usize, w: &[f64], a: &[f64], init: Option<&[f64]>) -> Vec<f64> {
        let mut z = vec![0.0; m * n];
        for c in 0..n {
            for r in 0..m {
                let mut s = init.map_or(0.0, |b| b[r]);
                for i in 0..k {
                    s += w[i * m + r] * a[c * k + i];
                }
                z[c * m + r] = s;
            }
        }
        z
    }

    #[test]
    fn every_build_gives_the_definitions_bits() {
        let mut g = rng::rng_from_key(31);
        let shapes = [
            (16, 11, 64),
            (16, 16, 64),
            (2, 16, 64),
            (1, 16, 40),
            (16, 64, 11),
            (11, 16, 64),
            (16, 2, 40),
            (7, 5, 3),
            (9, 3, 5),
            (17, 13, 6),
            (1, 1, 1),
            (24, 1, 9),
        ];
        for &(m, k, n) in &shapes {
            let w: Vec<f64> = (0..m * k).map(|_| rng::normal(&mut g)).collect();
            let a: Vec<f64> = (0..k * n).map(|_| rng::normal(&mut g)).collect();
            let b: Vec<f64> = (0..m).map(|_| rng::normal(&mut g)).collect();
            for init in [None, Some(b.as_slice())] {
                let want = naive(m, k, n, &w, &a, init);
                let mut at = vec![0.0; k * n];
                transpose(k, n, &a, &mut at);
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                for portable in [false, true] {
                    let run = |f: &dyn Fn(&mut [f64])| {
                        let mut z = vec![f64::NAN; m * n];
                        if portable {
                            with_portable(|| f(&mut z));
                        } else {
                            f(&mut z);
                        }
                        z
                    };
                    let z = run(&|z| gemm(m, k, n, &w, &a, init, z));
                    assert_eq!(
                        bits(&z),
                        bits(&want),
                        "gemm {m}x{k}x{n}, portable {portable}"
                    );
                    let z = run(&|z| gemm_at(m, k, n, &w, &at, init, z));
                    assert_eq!(
                        bits(&z),
                        bits(&want),
                        "gemm_at {m}x{k}x{n}, portable {portable}"
                    );
                }
            }
        }
    }

    #[test]
    fn transpose_moves_every_entry() {
        let src: Vec<f64> = (0..15).map(|v| v as f64).collect();
        let mut dst = vec![0.0; 15];
        transpose(3, 5, &src, &mut dst);
        for r in 0..3 {
            for c in 0..5 {
                assert_eq!(dst[r * 5 + c], src[c * 3 + r]);
            }
        }
    }
}
