//! Novelty prior: a state far from every state in D is unsafe.
//!
//! The paper calls a state unsafe "if it is novel (unseen) to the novice, or if pi_hat deviates
//! too far from pi*" and leaves the first half to psi's sigma. psi is trained only on states of
//! D, where the novice was fitted and its error is small; MC dropout and a GP with a normalised
//! prior then report a small sigma in novel states too (measured on Reacher: after one
//! episode the novice was let through on a new target, return -32 against the expert's -3).
//! This prior makes the first half explicit: with standardised inputs z and centres c_j covering
//! D (every state of D within `length / 2` of a centre),
//!
//! ```text
//! novelty(s) = 1 - max_j exp(-|z(s) - c_j|^2 / (2 length^2))      in [0, 1)
//! sigma'(s)  = sqrt(sigma(s)^2 + (std * novelty(s))^2)
//! ```
//!
//! so that far from D the UCB is at least `k * std`; with `std >= tau / k` the expert acts
//! there. `std = 0` turns it off (the paper's gate). One evaluation costs centres x dim
//! multiply-adds and one exp.
//!
//! At most `max_centers` centres are kept: past them the covering radius grows by 1.5x until
//! D fits. With the length unchanged, a state of D then scores up to `1 - exp(-r^2 / 2 l^2)`
//! (0.47 at r = 1.125 l, 0.76 at r = 1.69 l): measured on Hopper (11 dimensions, length 0.5,
//! std 2.0), D's own states went to the expert once D outgrew 512 centres and the run's
//! queries doubled from that episode on. With `widen` the length grows with the radius
//! (`max(length, 2 r)`), so that no state of D scores more than `1 - exp(-1/8)` whatever D's
//! size: the prior gets coarser as D spreads, rather than calling D novel.

use serde::{Deserialize, Serialize};

use super::dataset::Dataset;
use super::predictor::ErrorEstimate;
use super::tensors::{TensorError, TensorReader, TensorWriter};

/// Settings of the novelty prior.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct NoveltyConfig {
    /// Prior std of the error in a state infinitely far from D (0: off).
    pub std: f64,
    /// Length scale in standardised state units.
    pub length: f64,
    /// Most centres kept; past it the covering radius grows.
    pub max_centers: usize,
    /// Widen the length scale with the covering radius (`max(length, 2 radius)`).
    pub widen: bool,
}

impl Default for NoveltyConfig {
    fn default() -> Self {
        NoveltyConfig {
            std: 0.0,
            length: 1.0,
            max_centers: 512,
            widen: false,
        }
    }
}

/// Errors of the novelty prior's settings.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum NoveltyError {
    #[error("novelty std must be finite and >= 0, got {0}")]
    Std(f64),
    #[error("novelty length must be finite and > 0, got {0}")]
    Length(f64),
    #[error("novelty max_centers must be > 0")]
    Centers,
}

impl NoveltyConfig {
    pub fn check(&self) -> Result<(), NoveltyError> {
        if !(self.std.is_finite() && self.std >= 0.0) {
            return Err(NoveltyError::Std(self.std));
        }
        if !(self.length.is_finite() && self.length > 0.0) {
            return Err(NoveltyError::Length(self.length));
        }
        if self.max_centers == 0 {
            return Err(NoveltyError::Centers);
        }
        Ok(())
    }

    pub fn enabled(&self) -> bool {
        self.std > 0.0
    }
}

/// The fitted prior: standardisation of D's states and the centres covering them.
#[derive(Debug, Clone, PartialEq)]
pub struct NoveltyPrior {
    dim: usize,
    mean: Vec<f64>,
    inv_scale: Vec<f64>,
    /// Row-major, standardised.
    centers: Vec<f64>,
    std: f64,
    length: f64,
}

impl NoveltyPrior {
    /// Fits on the states of `data`; `None` when the prior is off or `data` is empty.
    pub fn fit(data: &Dataset, cfg: &NoveltyConfig) -> Result<Option<Self>, NoveltyError> {
        cfg.check()?;
        if !cfg.enabled() || data.is_empty() {
            return Ok(None);
        }
        let (n, d) = (data.len(), data.obs_dim());
        let mut mean = vec![0.0; d];
        for i in 0..n {
            for (m, x) in mean.iter_mut().zip(data.state(i)) {
                *m += x;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let mut var = vec![0.0; d];
        for i in 0..n {
            for ((v, x), m) in var.iter_mut().zip(data.state(i)).zip(&mean) {
                *v += (x - m) * (x - m);
            }
        }
        // A (nearly) constant coordinate is measured in its own units, not blown up.
        let inv_scale: Vec<f64> = var
            .iter()
            .map(|v| 1.0 / (v / n as f64).sqrt().max(1e-3))
            .collect();
        let z = |i: usize| -> Vec<f64> {
            data.state(i)
                .iter()
                .zip(&mean)
                .zip(&inv_scale)
                .map(|((x, m), s)| (x - m) * s)
                .collect()
        };
        // Greedy covering: a state becomes a centre if no centre is within the radius. If the
        // centres overflow, start again with a 1.5x radius (deterministic, no randomness).
        let mut radius = cfg.length / 2.0;
        let centers = loop {
            let mut centers: Vec<f64> = Vec::new();
            let mut overflow = false;
            for i in 0..n {
                let zi = z(i);
                let r2 = radius * radius;
                let covered = centers.chunks_exact(d).any(|c| {
                    c.iter()
                        .zip(&zi)
                        .map(|(a, b)| (a - b) * (a - b))
                        .sum::<f64>()
                        <= r2
                });
                if !covered {
                    if centers.len() / d == cfg.max_centers {
                        overflow = true;
                        break;
                    }
                    centers.extend_from_slice(&zi);
                }
            }
            if !overflow {
                break centers;
            }
            radius *= 1.5;
        };
        Ok(Some(NoveltyPrior {
            dim: d,
            mean,
            inv_scale,
            centers,
            std: cfg.std,
            length: if cfg.widen {
                cfg.length.max(2.0 * radius)
            } else {
                cfg.length
            },
        }))
    }

    pub fn input_dim(&self) -> usize {
        self.dim
    }

    pub fn centers(&self) -> usize {
        self.centers.len() / self.dim
    }

    /// 1 - max_j exp(-|z - c_j|^2 / 2 l^2); 1 for a state of the wrong length or non-finite.
    pub fn novelty(&self, state: &[f64]) -> f64 {
        if state.len() != self.dim {
            return 1.0;
        }
        let mut z = [0.0f64; 64];
        let zs: Vec<f64>;
        let z: &[f64] = if self.dim <= z.len() {
            for ((o, x), (m, s)) in z
                .iter_mut()
                .zip(state)
                .zip(self.mean.iter().zip(&self.inv_scale))
            {
                *o = (x - m) * s;
            }
            &z[..self.dim]
        } else {
            zs = state
                .iter()
                .zip(self.mean.iter().zip(&self.inv_scale))
                .map(|(x, (m, s))| (x - m) * s)
                .collect();
            &zs
        };
        let mut best = f64::INFINITY;
        for c in self.centers.chunks_exact(self.dim) {
            let d2: f64 = c.iter().zip(z).map(|(a, b)| (a - b) * (a - b)).sum();
            best = best.min(d2);
        }
        let nov = 1.0 - (-best / (2.0 * self.length * self.length)).exp();
        if nov.is_finite() {
            nov
        } else {
            1.0
        }
    }

    /// The estimate with the prior's variance added.
    pub fn inflate(&self, est: ErrorEstimate, state: &[f64]) -> ErrorEstimate {
        let extra = self.std * self.novelty(state);
        ErrorEstimate {
            mu: est.mu,
            sigma: (est.sigma * est.sigma + extra * extra).sqrt(),
        }
    }

    pub(crate) fn write(&self, w: &mut TensorWriter, prefix: &str) -> String {
        w.put_vec(&format!("{prefix}.mean"), &self.mean);
        w.put_vec(&format!("{prefix}.inv_scale"), &self.inv_scale);
        w.put(
            &format!("{prefix}.centers"),
            vec![self.centers(), self.dim],
            &self.centers,
        );
        w.put_vec(&format!("{prefix}.params"), &[self.std, self.length]);
        serde_json::json!({ "kind": "novelty", "dim": self.dim, "centers": self.centers() })
            .to_string()
    }

    pub(crate) fn read(r: &TensorReader, prefix: &str, dim: usize) -> Result<Self, TensorError> {
        let mean = r.vec(&format!("{prefix}.mean"), dim)?;
        let inv_scale = r.vec(&format!("{prefix}.inv_scale"), dim)?;
        let (shape, centers) = r.get(&format!("{prefix}.centers"))?;
        let params = r.vec(&format!("{prefix}.params"), 2)?;
        let bad = |why: &str| TensorError::Bad {
            name: format!("{prefix}.*"),
            why: why.to_string(),
        };
        if shape.len() != 2 || shape[1] != dim || shape[0] == 0 {
            return Err(bad("centres must be a non-empty [n, dim] matrix"));
        }
        let (std, length) = (params[0], params[1]);
        if !(std.is_finite() && std >= 0.0 && length.is_finite() && length > 0.0) {
            return Err(bad("std must be >= 0 and length > 0"));
        }
        if mean
            .iter()
            .chain(&inv_scale)
            .chain(&centers)
            .any(|v| !v.is_finite())
        {
            return Err(bad("non-finite value"));
        }
        Ok(NoveltyPrior {
            dim,
            mean,
            inv_scale,
            centers,
            std,
            length,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data() -> Dataset {
        let mut d = Dataset::new(2, 1);
        for i in 0..200 {
            let t = i as f64 / 200.0;
            d.push(&[t, 2.0 * t], &[0.0]).unwrap();
        }
        d
    }

    #[test]
    fn off_by_default_and_checked() {
        assert!(NoveltyPrior::fit(&data(), &NoveltyConfig::default())
            .unwrap()
            .is_none());
        let bad = NoveltyConfig {
            length: 0.0,
            std: 1.0,
            ..Default::default()
        };
        assert_eq!(
            NoveltyPrior::fit(&data(), &bad).unwrap_err(),
            NoveltyError::Length(0.0)
        );
    }

    #[test]
    fn small_on_data_large_far_away_and_sigma_grows() {
        let cfg = NoveltyConfig {
            std: 0.1,
            length: 0.5,
            max_centers: 512,
            widen: false,
        };
        let p = NoveltyPrior::fit(&data(), &cfg).unwrap().unwrap();
        // Every state of D is within length/2 of a centre: novelty <= 1 - exp(-1/8).
        let d = data();
        for i in 0..d.len() {
            assert!(p.novelty(d.state(i)) <= 1.0 - (-0.125f64).exp() + 1e-12);
        }
        assert!(p.novelty(&[5.0, -5.0]) > 0.999);
        let est = ErrorEstimate {
            mu: 0.01,
            sigma: 0.01,
        };
        let near = p.inflate(est, &[0.5, 1.0]);
        let far = p.inflate(est, &[5.0, -5.0]);
        assert!(near.sigma < 0.02 + 1e-3, "{near:?}");
        assert!(far.sigma > 0.099 && far.mu == 0.01, "{far:?}");
        assert_eq!(p.novelty(&[0.0]), 1.0);
        assert_eq!(p.novelty(&[f64::NAN, 0.0]), 1.0);
    }

    #[test]
    fn centres_are_capped() {
        let cfg = NoveltyConfig {
            std: 0.1,
            length: 0.01,
            max_centers: 16,
            widen: false,
        };
        let p = NoveltyPrior::fit(&data(), &cfg).unwrap().unwrap();
        assert!(p.centers() <= 16 && p.centers() > 0);
    }

    #[test]
    fn past_the_cap_widening_keeps_every_state_of_d_familiar() {
        let bound = 1.0 - (-0.125f64).exp() + 1e-12;
        let d = data();
        let worst = |widen: bool| {
            let cfg = NoveltyConfig {
                std: 0.1,
                length: 0.01,
                max_centers: 16,
                widen,
            };
            let p = NoveltyPrior::fit(&d, &cfg).unwrap().unwrap();
            (0..d.len())
                .map(|i| p.novelty(d.state(i)))
                .fold(0.0, f64::max)
        };
        // Without widening the radius outgrew the length: states of D score as novel.
        assert!(worst(false) > 0.5, "{}", worst(false));
        assert!(worst(true) <= bound, "{}", worst(true));
        // Under the cap nothing changes.
        let cfg = |widen| NoveltyConfig {
            std: 0.1,
            length: 0.5,
            max_centers: 512,
            widen,
        };
        assert_eq!(
            NoveltyPrior::fit(&d, &cfg(true)).unwrap(),
            NoveltyPrior::fit(&d, &cfg(false)).unwrap()
        );
    }

    #[test]
    fn file_round_trip() {
        let cfg = NoveltyConfig {
            std: 0.2,
            length: 0.7,
            max_centers: 64,
            widen: true,
        };
        let p = NoveltyPrior::fit(&data(), &cfg).unwrap().unwrap();
        let mut w = TensorWriter::new();
        p.write(&mut w, "nov");
        let bytes = w.to_bytes().unwrap();
        let r = TensorReader::new(&bytes).unwrap();
        assert_eq!(NoveltyPrior::read(&r, "nov", 2).unwrap(), p);
    }
}
