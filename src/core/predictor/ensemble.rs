//! A deep ensemble: K networks, each trained on a bootstrap sample of the data with its own
//! seed (the novelty signal of EnsembleDAgger / ThriftyDAgger). mu is the members' mean, sigma
//! their spread, plus a validation-calibrated noise variance as in [`super::McDropout`].

use std::cell::RefCell;

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::mc_dropout::{calibrate, Calibration};
use super::{check_xy, meta_from, meta_to, ErrorEstimate, ErrorPredictor, PredictorError};
use crate::core::nn::{Loss, Mlp, MlpMeta, MlpSpec, TrainConfig};
use crate::core::rng;
use crate::core::tensors::{TensorReader, TensorWriter};

/// Settings of [`Ensemble`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EnsembleConfig {
    pub members: usize,
    pub hidden: Vec<usize>,
    pub train: TrainConfig,
    pub calibration: Calibration,
}

impl Default for EnsembleConfig {
    fn default() -> Self {
        EnsembleConfig {
            members: 5,
            hidden: vec![16, 16],
            train: TrainConfig {
                l2: 0.01,
                ..TrainConfig::default()
            },
            calibration: Calibration::Scale,
        }
    }
}

#[derive(Serialize, Deserialize)]
struct EnsMeta {
    nets: Vec<MlpMeta>,
}

/// K bootstrap networks.
#[derive(Debug, Clone, PartialEq)]
pub struct Ensemble {
    nets: Vec<Mlp>,
    noise_var: f64,
    scale: f64,
}

thread_local! {
    static SCRATCH: RefCell<Vec<f64>> = const { RefCell::new(Vec::new()) };
}

impl Ensemble {
    pub fn new(nets: Vec<Mlp>, noise_var: f64, scale: f64) -> Result<Self, PredictorError> {
        if !(scale >= 1.0 && scale.is_finite()) {
            return Err(PredictorError::Config(format!("scale {scale}")));
        }
        if nets.len() < 2 {
            return Err(PredictorError::Config(
                "an ensemble needs at least 2 members".into(),
            ));
        }
        let d = nets[0].input_dim();
        if nets
            .iter()
            .any(|n| n.input_dim() != d || n.output_dim() != 1 || n.loss() != Loss::Mse)
        {
            return Err(PredictorError::Config(
                "members must be one-output regressors of one input size".into(),
            ));
        }
        if !(noise_var >= 0.0 && noise_var.is_finite()) {
            return Err(PredictorError::Config(format!("noise_var {noise_var}")));
        }
        Ok(Ensemble {
            nets,
            noise_var,
            scale,
        })
    }

    pub fn fit(
        cfg: &EnsembleConfig,
        x: &DMatrix<f64>,
        y: &[f64],
        seed: u64,
    ) -> Result<Self, PredictorError> {
        check_xy(x, y, 2)?;
        let n = y.len();
        let mut nets = Vec::with_capacity(cfg.members);
        let mut inbag = vec![0u32; n];
        for k in 0..cfg.members {
            let s = rng::derive(seed, 0xE05 + k as u64);
            let mut r = rng::rng_from_key(s);
            let idx: Vec<usize> = (0..n).map(|_| rng::below(&mut r, n)).collect();
            for &i in &idx {
                if k == 0 {
                    inbag[i] |= 1;
                }
            }
            let xb = x.select_columns(idx.iter());
            let yb = DMatrix::from_iterator(1, n, idx.iter().map(|&i| y[i]));
            let mut net = Mlp::new(MlpSpec::new(x.nrows(), &cfg.hidden, 1, 0.0), Loss::Mse, s)?;
            net.fit(&xb, &yb, &cfg.train, s)?;
            nets.push(net);
        }
        let mut e = Ensemble::new(nets, 0.0, 1.0)?;
        if cfg.calibration != Calibration::None {
            // out-of-bag points of the first member approximate held-out data
            let oob: Vec<usize> = (0..n).filter(|&i| inbag[i] == 0).collect();
            let idx: Vec<usize> = if oob.len() >= 5 {
                oob
            } else {
                (0..n).collect()
            };
            let est: Vec<(f64, f64)> = idx
                .iter()
                .map(|&i| {
                    let e = e.predict(x.column(i).as_slice(), 0);
                    (e.mu, e.sigma)
                })
                .collect();
            let yv: Vec<f64> = idx.iter().map(|&i| y[i]).collect();
            (e.noise_var, e.scale) = calibrate(cfg.calibration, &yv, &est);
        }
        Ok(e)
    }

    pub fn members(&self) -> &[Mlp] {
        &self.nets
    }
    pub fn noise_var(&self) -> f64 {
        self.noise_var
    }

    pub(crate) fn write(&self, w: &mut TensorWriter, prefix: &str) -> serde_json::Value {
        let nets = self
            .nets
            .iter()
            .enumerate()
            .map(|(k, n)| n.write(w, &format!("{prefix}.m{k}")))
            .collect();
        w.put_vec(
            &format!("{prefix}.calibration"),
            &[self.noise_var, self.scale],
        );
        meta_to(&EnsMeta { nets })
    }

    pub(crate) fn read(
        r: &TensorReader<'_>,
        prefix: &str,
        meta: serde_json::Value,
    ) -> Result<Self, PredictorError> {
        let meta: EnsMeta = meta_from(meta)?;
        let nets = meta
            .nets
            .iter()
            .enumerate()
            .map(|(k, m)| Mlp::read(r, &format!("{prefix}.m{k}"), m))
            .collect::<Result<Vec<_>, _>>()?;
        let c = r.vec(&format!("{prefix}.calibration"), 2)?;
        Ensemble::new(nets, c[0], c[1])
    }
}

impl ErrorPredictor for Ensemble {
    fn input_dim(&self) -> usize {
        self.nets[0].input_dim()
    }

    /// Deterministic: `key` is unused.
    fn predict(&self, state: &[f64], _key: u64) -> ErrorEstimate {
        if state.len() != self.input_dim() {
            return ErrorEstimate::NAN;
        }
        SCRATCH.with(|cell| {
            let mut scratch = cell.borrow_mut();
            let k = self.nets.len() as f64;
            let (mut s, mut s2) = (0.0, 0.0);
            let mut out = [0.0];
            let mut vals = [0.0f64; 64];
            for (i, net) in self.nets.iter().enumerate() {
                net.forward_into(state, &mut out, &mut scratch);
                if i < 64 {
                    vals[i] = out[0];
                }
                s += out[0];
                s2 += out[0] * out[0];
            }
            let mean = s / k;
            let var = if self.nets.len() <= 64 {
                vals[..self.nets.len()]
                    .iter()
                    .map(|v| (v - mean) * (v - mean))
                    .sum::<f64>()
                    / (k - 1.0)
            } else {
                ((s2 - k * mean * mean) / (k - 1.0)).max(0.0)
            };
            ErrorEstimate {
                mu: mean,
                sigma: self.scale * (var + self.noise_var).sqrt(),
            }
        })
    }
}
