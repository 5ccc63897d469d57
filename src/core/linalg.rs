//! Blocked dense linear algebra for the Gaussian processes: Cholesky factorisation, triangular
//! solves and the inverse of a covariance from its factor. Right-looking blocked algorithms:
//! small unblocked kernels on `NB`-wide panels and the O(n^3) part as matrix products
//! (nalgebra's `gemm`, which runs matrixmultiply's packed kernels), so the cost per flop is
//! that of a good gemm rather than of a scalar loop.

//!
//! The O(n^3) parts run on up to [`threads`] threads (default 1; [`set_threads`]): the
//! Cholesky's trailing update by block columns, the triangular inverse by block columns, the
//! inverse's product by block rows. Every block is computed by the same calls whatever the
//! thread count, so the results are bit-identical for any number of threads.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use nalgebra::{DMatrix, DMatrixViewMut};

/// Panel width of the blocked algorithms.
const NB: usize = 64;

/// Below this many rows a parallel step is not worth its thread start.
const PAR_MIN: usize = 256;

static THREADS: AtomicUsize = AtomicUsize::new(1);

/// The number of threads the blocked algorithms use (at least 1).
pub fn threads() -> usize {
    THREADS.load(Ordering::Relaxed).max(1)
}

/// Sets the number of threads of the blocked algorithms, process-wide (0 counts as 1). The
/// arbiter keeps the default, 1: its retrain must not take the core its decisions run on.
pub fn set_threads(n: usize) {
    THREADS.store(n.max(1), Ordering::Relaxed);
}

/// `f` on every item, on up to `threads()` threads (the next free thread takes the next item);
/// the results in item order.
fn par_map<T: Send, R: Send>(items: Vec<T>, big: bool, f: impl Fn(T) -> R + Sync) -> Vec<R> {
    let t = if big { threads().min(items.len()) } else { 1 };
    if t <= 1 {
        return items.into_iter().map(f).collect();
    }
    let n = items.len();
    let queue = Mutex::new(items.into_iter().enumerate());
    let out: Vec<Mutex<Option<R>>> = (0..n).map(|_| Mutex::new(None)).collect();
    std::thread::scope(|s| {
        for _ in 0..t {
            s.spawn(|| loop {
                let next = match queue.lock() {
                    Ok(mut q) => q.next(),
                    Err(_) => None,
                };
                let Some((i, item)) = next else { break };
                let r = f(item);
                if let Ok(mut slot) = out[i].lock() {
                    *slot = Some(r);
                }
            });
        }
    });
    out.into_iter()
        .filter_map(|m| m.into_inner().ok().flatten())
        .collect()
}

/// In place: the lower Cholesky factor L of the symmetric positive-definite `a` (only its lower
/// triangle is read); the strict upper triangle is zeroed. `false` if `a` is not (numerically)
/// positive definite, in which case `a` holds garbage.
pub fn cholesky_in_place(a: &mut DMatrix<f64>) -> bool {
    let n = a.nrows();
    if a.ncols() != n {
        return false;
    }
    let mut k = 0;
    while k < n {
        let kb = NB.min(n - k);
        // 1. the diagonal block, unblocked (right-looking within the block)
        {
            let s = a.as_mut_slice();
            for j in k..k + kb {
                let d = s[j * n + j];
                if d.is_nan() || d <= 0.0 {
                    return false;
                }
                let ljj = d.sqrt();
                s[j * n + j] = ljj;
                let inv = 1.0 / ljj;
                for i in j + 1..n {
                    s[j * n + i] *= inv;
                }
                // update the rest of the block's columns (rows down to n: the panel below
                // the block is updated by the same column operations)
                for c in j + 1..k + kb {
                    let lcj = s[j * n + c];
                    if lcj != 0.0 {
                        let (head, tail) = s.split_at_mut(c * n);
                        let colj = &head[j * n + c..j * n + n];
                        let colc = &mut tail[c..n];
                        for (x, l) in colc.iter_mut().zip(colj) {
                            *x -= lcj * l;
                        }
                    }
                }
            }
        }
        // 2. (the panel below the block was solved in step 1.) 3. trailing update, lower part
        // only, one block column at a time (in parallel): A22 -= L21 L21^T
        let r0 = k + kb;
        if r0 < n {
            let l21 = a.view((r0, k), (n - r0, kb)).clone_owned();
            let cols: Vec<(usize, &mut [f64])> = a.as_mut_slice()[r0 * n..]
                .chunks_mut(NB * n)
                .enumerate()
                .map(|(b, c)| (r0 + b * NB, c))
                .collect();
            par_map(cols, n - r0 >= PAR_MIN, |(c0, c)| {
                let cb = c.len() / n;
                let lhs = l21.rows(c0 - r0, n - c0);
                let rhs_t = l21.rows(c0 - r0, cb).transpose();
                DMatrixViewMut::from_slice(c, n, cb)
                    .view_mut((c0, 0), (n - c0, cb))
                    .gemm(-1.0, &lhs, &rhs_t, 1.0);
            });
        }
        k += kb;
    }
    for j in 1..n {
        for i in 0..j {
            a[(i, j)] = 0.0;
        }
    }
    true
}

/// In place: `b = L[off.., off..]^-1 b` for the lower-triangular `l` (`b` has `n - off` rows).
pub fn solve_lower_in_place(l: &DMatrix<f64>, off: usize, b: &mut DMatrix<f64>) {
    let n = l.nrows();
    let m = n - off;
    debug_assert_eq!(b.nrows(), m);
    let r = b.ncols();
    let ls = l.as_slice();
    let mut k = 0;
    while k < m {
        let kb = NB.min(m - k);
        {
            let bs = b.as_mut_slice();
            for c in 0..r {
                let col = &mut bs[c * m..(c + 1) * m];
                for j in k..k + kb {
                    let lc = &ls[(off + j) * n + off..(off + j + 1) * n];
                    let v = col[j] / lc[j];
                    col[j] = v;
                    if v != 0.0 {
                        for i in j + 1..k + kb {
                            col[i] -= lc[i] * v;
                        }
                    }
                }
            }
        }
        if k + kb < m {
            let xk = b.rows(k, kb).clone_owned();
            let lpanel = l.view((off + k + kb, off + k), (m - k - kb, kb));
            b.rows_mut(k + kb, m - k - kb).gemm(-1.0, &lpanel, &xk, 1.0);
        }
        k += kb;
    }
}

/// In place: `v = L^-1 v` for a vector.
pub fn forward_subst(l: &DMatrix<f64>, v: &mut [f64]) {
    let n = l.nrows();
    let ls = l.as_slice();
    for j in 0..n {
        let col = &ls[j * n..(j + 1) * n];
        v[j] /= col[j];
        let vj = v[j];
        if vj != 0.0 {
            for i in j + 1..n {
                v[i] -= col[i] * vj;
            }
        }
    }
}

/// In place: `v = L^-T v` for a vector.
pub fn backward_subst(l: &DMatrix<f64>, v: &mut [f64]) {
    let n = l.nrows();
    let ls = l.as_slice();
    for j in (0..n).rev() {
        let col = &ls[j * n..(j + 1) * n];
        let mut s = v[j];
        for i in j + 1..n {
            s -= col[i] * v[i];
        }
        v[j] = s / col[j];
    }
}

/// `K^-1 v` from the factor L of K.
pub fn chol_solve(l: &DMatrix<f64>, v: &[f64]) -> Vec<f64> {
    let mut x = v.to_vec();
    forward_subst(l, &mut x);
    backward_subst(l, &mut x);
    x
}

/// L^-1 for the lower-triangular `l` (lower triangular; blocked, n^3 / 3 flops).
pub fn lower_inverse(l: &DMatrix<f64>) -> DMatrix<f64> {
    let n = l.nrows();
    let mut inv = DMatrix::zeros(n, n);
    // block column j0 of L^-1 is zero above row j0 and solves L[j0.., j0..] Y = E: the blocks
    // are independent (in parallel)
    let cols: Vec<(usize, &mut [f64])> = inv
        .as_mut_slice()
        .chunks_mut(NB * n)
        .enumerate()
        .map(|(b, c)| (b * NB, c))
        .collect();
    par_map(cols, n >= PAR_MIN, |(j0, c)| {
        let jb = c.len() / n;
        let mut e = DMatrix::zeros(n - j0, jb);
        for i in 0..jb {
            e[(i, i)] = 1.0;
        }
        solve_lower_in_place(l, j0, &mut e);
        for i in 0..jb {
            c[i * n + j0..(i + 1) * n].copy_from_slice(e.column(i).as_slice());
        }
    });
    inv
}

/// K^-1 = L^-T L^-1 from the Cholesky factor L of K. Only the lower triangle (with the
/// diagonal) is computed; the strict upper triangle is left zero. About n^3 / 3 + n^3 / 3 flops.
pub fn inverse_lower_from_factor(l: &DMatrix<f64>) -> DMatrix<f64> {
    let n = l.nrows();
    let li = lower_inverse(l);
    // K^-1[i0 block, 0..i0+ib] = Li[i0.., i0 block]^T Li[i0.., 0..i0+ib], block rows in parallel
    let rows: Vec<usize> = (0..n).step_by(NB).collect();
    let blocks = par_map(rows, n >= PAR_MIN, |i0| {
        let ib = NB.min(n - i0);
        let lhs = li.view((i0, i0), (n - i0, ib)).transpose();
        let rhs = li.view((i0, 0), (n - i0, i0 + ib));
        let mut blk = DMatrix::zeros(ib, i0 + ib);
        blk.gemm(1.0, &lhs, &rhs, 0.0);
        (i0, blk)
    });
    let mut k = DMatrix::zeros(n, n);
    for (i0, blk) in blocks {
        let ib = blk.nrows();
        for j in 0..i0 + ib {
            // lower triangle only: rows max(i0, j).. of column j
            for i in i0.max(j)..i0 + ib {
                k[(i, j)] = blk[(i - i0, j)];
            }
        }
    }
    k
}

/// `V V^T` for `V` (`m x n`), both triangles filled; the lower block columns are products of
/// the panels (gemm), about m^2 n flops.
pub fn syrk_lower(v: &DMatrix<f64>) -> DMatrix<f64> {
    let m = v.nrows();
    let mut out = DMatrix::zeros(m, m);
    let mut c0 = 0;
    while c0 < m {
        let cb = NB.min(m - c0);
        let lhs = v.rows(c0, m - c0);
        let rhs_t = v.rows(c0, cb).transpose();
        out.view_mut((c0, c0), (m - c0, cb))
            .gemm(1.0, &lhs, &rhs_t, 0.0);
        c0 += cb;
    }
    for j in 1..m {
        for i in 0..j {
            out[(i, j)] = out[(j, i)];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::rng;

    fn spd(n: usize, seed: u64) -> DMatrix<f64> {
        let mut r = rng::rng_from_key(seed);
        let g = DMatrix::from_fn(n, n, |_, _| rng::normal(&mut r));
        let mut a = &g * g.transpose() / n as f64;
        for i in 0..n {
            a[(i, i)] += 0.1;
        }
        a
    }

    #[test]
    fn blocked_cholesky_solves_and_inverse_match_nalgebra() {
        // sizes below, at and across several panel widths
        for n in [1usize, 5, 64, 65, 150, 203] {
            let a = spd(n, n as u64);
            let mut l = a.clone();
            assert!(cholesky_in_place(&mut l));
            let reference = nalgebra::Cholesky::new(a.clone()).unwrap().unpack();
            let err = (&l - &reference).amax();
            assert!(err < 1e-10, "n={n}: factor differs by {err}");
            let rec = (&l * l.transpose() - &a).amax();
            assert!(rec < 1e-10, "n={n}: L L^T - A = {rec}");
            // multi-column triangular solve
            let mut r = rng::rng_from_key(9);
            let b = DMatrix::from_fn(n, 7, |_, _| rng::normal(&mut r));
            let mut x = b.clone();
            solve_lower_in_place(&l, 0, &mut x);
            assert!((&l * &x - &b).amax() < 1e-9, "n={n}: L X != B");
            let p = syrk_lower(&b);
            assert!((&p - &b * b.transpose()).amax() < 1e-10, "n={n}: syrk");
            // vector solve
            let v: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
            let s = chol_solve(&l, &v);
            let back = &a * nalgebra::DVector::from_column_slice(&s);
            for i in 0..n {
                assert!((back[i] - v[i]).abs() < 1e-8, "n={n}: K K^-1 v != v");
            }
            // inverse (lower triangle)
            let kl = inverse_lower_from_factor(&l);
            let full = a.clone().try_inverse().unwrap();
            for j in 0..n {
                for i in j..n {
                    assert!(
                        (kl[(i, j)] - full[(i, j)]).abs() < 1e-8 * full.amax().max(1.0),
                        "n={n}: K^-1[{i},{j}]"
                    );
                }
            }
        }
    }

    /// The parallel blocks give the same bits as one thread (sizes past the parallel threshold,
    /// with a short last block), and still match nalgebra's dense factor and inverse.
    #[test]
    fn threaded_factor_and_inverse_are_bit_identical_to_serial() {
        for n in [300usize, 517] {
            let a = spd(n, 3 + n as u64);
            let run = |t: usize| {
                set_threads(t);
                let mut l = a.clone();
                assert!(cholesky_in_place(&mut l));
                let k = inverse_lower_from_factor(&l);
                set_threads(1);
                (l, k)
            };
            let (l1, k1) = run(1);
            let (l2, k2) = run(2);
            let (l3, k3) = run(3);
            let bits = |m: &DMatrix<f64>| m.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&l1), bits(&l2), "n={n}: factor, 2 threads");
            assert_eq!(bits(&l1), bits(&l3), "n={n}: factor, 3 threads");
            assert_eq!(bits(&k1), bits(&k2), "n={n}: inverse, 2 threads");
            assert_eq!(bits(&k1), bits(&k3), "n={n}: inverse, 3 threads");
            // and they are a factor and an inverse (products: nalgebra's dense Cholesky and
            // inverse are slow unoptimised at these sizes)
            assert!(
                (&l2 * l2.transpose() - &a).amax() < 1e-10,
                "n={n}: L L^T - A"
            );
            let mut full = k2.clone();
            for j in 1..n {
                for i in 0..j {
                    full[(i, j)] = full[(j, i)];
                }
            }
            let eye = &full * &a;
            let err = (eye - DMatrix::<f64>::identity(n, n)).amax();
            assert!(err < 1e-8, "n={n}: K^-1 K - I = {err}");
        }
    }

    #[test]
    fn cholesky_rejects_indefinite() {
        let mut a = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(!cholesky_in_place(&mut a));
        let mut b = DMatrix::from_row_slice(2, 2, &[f64::NAN, 0.0, 0.0, 1.0]);
        assert!(!cholesky_in_place(&mut b));
    }
}
