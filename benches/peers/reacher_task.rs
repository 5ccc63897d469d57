//! The synthetic Reacher-like task of the core benchmarks, shared by `benches/core.rs` and
//! `benches/core_gp.rs` (included with `#[path]`). The Python peers read the very same samples
//! from the CSV files [`write_csv`] writes, so both sides fit identical data.
//!
//! Observation (11-d, as MuJoCo's Reacher-v5): cos q1, cos q2, sin q1, sin q2, target x, y,
//! q1', q2', fingertip - target (x, y), and an 11th near-constant coordinate (Reacher's z).
//! Expert action: a PD-like law towards the target (the novice's regression target).
//! Error surface (psi's target): the norm of a novice's error, nonlinear in the arm pose and
//! the distance to the target, plus noise.

#![allow(dead_code)]

use std::io::Write;

use bagger::core::rng;
use nalgebra::DMatrix;

pub const OBS: usize = 11;
pub const ACT: usize = 2;

/// `n` observations (`11 x n`), expert actions (`2 x n`) and errors (`n`), seeded.
pub fn generate(n: usize, seed: u64) -> (DMatrix<f64>, DMatrix<f64>, Vec<f64>) {
    let mut r = rng::rng_from_key(seed);
    let mut x = DMatrix::zeros(OBS, n);
    let mut a = DMatrix::zeros(ACT, n);
    let mut e = Vec::with_capacity(n);
    let pi = std::f64::consts::PI;
    for j in 0..n {
        let q1 = (rng::uniform(&mut r) * 2.0 - 1.0) * pi;
        let q2 = (rng::uniform(&mut r) * 2.0 - 1.0) * pi;
        let (tx, ty) = loop {
            let tx = (rng::uniform(&mut r) * 2.0 - 1.0) * 0.2;
            let ty = (rng::uniform(&mut r) * 2.0 - 1.0) * 0.2;
            if tx * tx + ty * ty < 0.04 {
                break (tx, ty);
            }
        };
        let qd1 = 2.0 * rng::normal(&mut r);
        let qd2 = 2.0 * rng::normal(&mut r);
        let fx = 0.1 * q1.cos() + 0.11 * (q1 + q2).cos();
        let fy = 0.1 * q1.sin() + 0.11 * (q1 + q2).sin();
        let (vx, vy) = (fx - tx, fy - ty);
        let obs = [
            q1.cos(),
            q2.cos(),
            q1.sin(),
            q2.sin(),
            tx,
            ty,
            qd1,
            qd2,
            vx,
            vy,
            0.01 * rng::normal(&mut r),
        ];
        x.column_mut(j).copy_from_slice(&obs);
        let act = [
            (-4.0 * (vx * q1.sin() - vy * q1.cos()) - 0.05 * qd1).tanh(),
            (-3.0 * (vx * (q1 + q2).sin() - vy * (q1 + q2).cos()) - 0.05 * qd2).tanh(),
        ];
        a.column_mut(j).copy_from_slice(&act);
        let dist = (vx * vx + vy * vy).sqrt();
        let err = 0.05
            + 0.3 * dist * (1.0 + 0.5 * (2.0 * q2).sin())
            + 0.02 * (qd1 * qd1 + qd2 * qd2).sqrt() * (1.0 + q1.cos()) / 2.0
            + 0.02 * rng::normal(&mut r);
        e.push(err);
    }
    (x, a, e)
}

/// Writes `x` (columns are samples) and the extra columns as CSV rows: 11 observation values,
/// then `extra` rows' values.
pub fn write_csv(
    path: &std::path::Path,
    x: &DMatrix<f64>,
    extra: &[&[f64]],
) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    for j in 0..x.ncols() {
        let mut first = true;
        for v in x.column(j).iter().chain(extra.iter().map(|c| &c[j])) {
            if !first {
                f.write_all(b",")?;
            }
            first = false;
            write!(f, "{v:e}")?;
        }
        f.write_all(b"\n")?;
    }
    f.flush()
}
