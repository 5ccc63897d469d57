//! Box-constrained minimisation: a projected L-BFGS with backtracking (Armijo) line search
//! and scipy L-BFGS-B's stopping rules (`ftol` on the relative decrease, `gtol` on the
//! largest projected-gradient component). Used for the GP hyperparameters in log space.

/// Pairs (s, y) the L-BFGS keeps.
const MEM: usize = 10;

/// The box `[lower, upper]` (every coordinate) and the stopping rules.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxLbfgs {
    pub lower: f64,
    pub upper: f64,
    pub max_iter: usize,
    /// Stop when an iteration lowers f by less than this, relatively.
    pub ftol: f64,
    /// Stop when the largest projected-gradient component is below this.
    pub gtol: f64,
}

impl BoxLbfgs {
    /// Minimises `f` (value and gradient, `None` where it cannot be evaluated) within the box
    /// from `x0` (clamped into it); the last point and its value, or `None` when `f` fails at
    /// the start.
    pub fn minimize(
        &self,
        mut f: impl FnMut(&[f64]) -> Option<(f64, Vec<f64>)>,
        x0: &[f64],
    ) -> Option<(Vec<f64>, f64)> {
        let (lo, hi, max_iter) = (self.lower, self.upper, self.max_iter);
        let (ftol, gtol) = (self.ftol, self.gtol);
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
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
fn axpy(a: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}
