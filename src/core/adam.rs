//! Adam (Kingma and Ba, 2015) over a network's weight matrices and bias vectors: first and
//! second moment estimates with bias correction, one step per minibatch.

use nalgebra::{DMatrix, DVector};

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

/// The optimiser's state: the step count and both moments of every parameter.
#[derive(Debug, Clone)]
pub struct Adam {
    t: i32,
    mw: Vec<DMatrix<f64>>,
    vw: Vec<DMatrix<f64>>,
    mb: Vec<DVector<f64>>,
    vb: Vec<DVector<f64>>,
}

impl Adam {
    /// Zero moments for parameters shaped as `weights` and `biases`.
    pub fn new(weights: &[DMatrix<f64>], biases: &[DVector<f64>]) -> Self {
        let mw: Vec<DMatrix<f64>> = weights
            .iter()
            .map(|w| DMatrix::zeros(w.nrows(), w.ncols()))
            .collect();
        let mb: Vec<DVector<f64>> = biases.iter().map(|b| DVector::zeros(b.len())).collect();
        Adam {
            t: 0,
            vw: mw.clone(),
            mw,
            vb: mb.clone(),
            mb,
        }
    }

    /// One step of size `lr` along the gradients `gw`, `gb` (shaped as the parameters).
    pub fn step(
        &mut self,
        weights: &mut [DMatrix<f64>],
        biases: &mut [DVector<f64>],
        gw: &[DMatrix<f64>],
        gb: &[DVector<f64>],
        lr: f64,
    ) {
        self.t += 1;
        let c1 = 1.0 - BETA1.powi(self.t);
        let c2 = 1.0 - BETA2.powi(self.t);
        for l in 0..weights.len() {
            update(
                weights[l].as_mut_slice(),
                gw[l].as_slice(),
                self.mw[l].as_mut_slice(),
                self.vw[l].as_mut_slice(),
                (lr, c1, c2),
            );
            update(
                biases[l].as_mut_slice(),
                gb[l].as_slice(),
                self.mb[l].as_mut_slice(),
                self.vb[l].as_mut_slice(),
                (lr, c1, c2),
            );
        }
    }
}

/// `p -= lr * mhat / (sqrt(vhat) + eps)` after updating the moments `m`, `v` with `g`;
/// `c1`, `c2` are the bias corrections. On AVX2 the same operations run four lanes wide
/// (IEEE division and square root are exactly rounded: the same bits).
fn update(p: &mut [f64], g: &[f64], m: &mut [f64], v: &mut [f64], c: (f64, f64, f64)) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            unsafe { update_avx2(p, g, m, v, c) };
            return;
        }
    }
    update_body(p, g, m, v, c);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn update_avx2(p: &mut [f64], g: &[f64], m: &mut [f64], v: &mut [f64], c: (f64, f64, f64)) {
    update_body(p, g, m, v, c);
}

#[inline(always)]
fn update_body(
    p: &mut [f64],
    g: &[f64],
    m: &mut [f64],
    v: &mut [f64],
    (lr, c1, c2): (f64, f64, f64),
) {
    let n = p.len();
    let (g, m, v) = (&g[..n], &mut m[..n], &mut v[..n]);
    for i in 0..n {
        m[i] = BETA1 * m[i] + (1.0 - BETA1) * g[i];
        v[i] = BETA2 * v[i] + (1.0 - BETA2) * g[i] * g[i];
        let mhat = m[i] / c1;
        let vhat = v[i] / c2;
        p[i] -= lr * mhat / (vhat.sqrt() + EPS);
    }
}
