//! The novice policy: an MLP regressing the expert's action on the observation, with outputs
//! clipped to the action bounds. Paper sizes: 2x16 (Reacher), 2x32 (Hopper).

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::dataset::Dataset;
use super::nn::{FitReport, Loss, Mlp, MlpMeta, MlpSpec, NnError, TrainConfig};
use super::tensors::{TensorError, TensorReader, TensorWriter};

/// Errors of the novice policy.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error("network: {0}")]
    Nn(#[from] NnError),
    #[error("model file: {0}")]
    Tensor(#[from] TensorError),
    #[error("state has length {got}, expected {expected}")]
    StateLength { expected: usize, got: usize },
    #[error("bounds: {0}")]
    Bounds(String),
}

/// How the novice is built and trained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PolicyConfig {
    pub hidden: Vec<usize>,
    pub train: TrainConfig,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self::reacher()
    }
}

impl PolicyConfig {
    /// Paper setting for Reacher: 2x16 ReLU.
    pub fn reacher() -> Self {
        PolicyConfig {
            hidden: vec![16, 16],
            train: TrainConfig::default(),
        }
    }
    /// Paper setting for Hopper: 2x32 ReLU.
    pub fn hopper() -> Self {
        PolicyConfig {
            hidden: vec![32, 32],
            train: TrainConfig::default(),
        }
    }
}

/// Per-dimension action bounds (`-inf` / `inf` for an unbounded side).
#[derive(Debug, Clone, PartialEq)]
pub struct ActionBounds {
    pub low: Vec<f64>,
    pub high: Vec<f64>,
}

impl ActionBounds {
    pub fn unbounded(dim: usize) -> Self {
        ActionBounds {
            low: vec![f64::NEG_INFINITY; dim],
            high: vec![f64::INFINITY; dim],
        }
    }

    pub fn new(low: Vec<f64>, high: Vec<f64>) -> Result<Self, PolicyError> {
        if low.len() != high.len() {
            return Err(PolicyError::Bounds(format!(
                "{} low vs {} high",
                low.len(),
                high.len()
            )));
        }
        if low
            .iter()
            .zip(&high)
            .any(|(l, h)| l.is_nan() || h.is_nan() || l > h)
        {
            return Err(PolicyError::Bounds(
                "low must be <= high and not NaN".into(),
            ));
        }
        Ok(ActionBounds { low, high })
    }

    pub fn dim(&self) -> usize {
        self.low.len()
    }

    #[inline]
    pub fn clip(&self, a: &mut [f64]) {
        for i in 0..a.len().min(self.low.len()) {
            a[i] = a[i].clamp(self.low[i], self.high[i]);
        }
    }

    fn to_json(&self) -> Vec<(Option<f64>, Option<f64>)> {
        self.low
            .iter()
            .zip(&self.high)
            .map(|(l, h)| (l.is_finite().then_some(*l), h.is_finite().then_some(*h)))
            .collect()
    }

    fn from_json(v: &[(Option<f64>, Option<f64>)]) -> Result<Self, PolicyError> {
        Self::new(
            v.iter()
                .map(|(l, _)| l.unwrap_or(f64::NEG_INFINITY))
                .collect(),
            v.iter().map(|(_, h)| h.unwrap_or(f64::INFINITY)).collect(),
        )
    }
}

#[derive(Serialize, Deserialize)]
struct PolicyMeta {
    net: MlpMeta,
    bounds: Vec<(Option<f64>, Option<f64>)>,
}

/// The novice: observation -> action.
#[derive(Debug, Clone, PartialEq)]
pub struct NovicePolicy {
    net: Mlp,
    bounds: ActionBounds,
}

impl NovicePolicy {
    /// Wraps a trained network.
    pub fn from_net(net: Mlp, bounds: ActionBounds) -> Result<Self, PolicyError> {
        if net.loss() != Loss::Mse || bounds.dim() != net.output_dim() {
            return Err(PolicyError::Bounds(format!(
                "{}-d bounds for a {}-output network",
                bounds.dim(),
                net.output_dim()
            )));
        }
        Ok(NovicePolicy { net, bounds })
    }

    /// Trains a novice on all of `data` (deterministic given `seed`).
    pub fn fit(
        data: &Dataset,
        cfg: &PolicyConfig,
        bounds: ActionBounds,
        seed: u64,
    ) -> Result<(Self, FitReport), PolicyError> {
        Self::fit_matrices(
            &data.states_matrix(),
            &data.actions_matrix(),
            cfg,
            bounds,
            seed,
        )
    }

    /// Trains on `x` (`obs x n`) and `y` (`act x n`).
    pub fn fit_matrices(
        x: &DMatrix<f64>,
        y: &DMatrix<f64>,
        cfg: &PolicyConfig,
        bounds: ActionBounds,
        seed: u64,
    ) -> Result<(Self, FitReport), PolicyError> {
        if bounds.dim() != y.nrows() {
            return Err(PolicyError::Bounds(format!(
                "{}-d bounds for {}-d actions",
                bounds.dim(),
                y.nrows()
            )));
        }
        let mut net = Mlp::new(
            MlpSpec::new(x.nrows(), &cfg.hidden, y.nrows(), 0.0),
            Loss::Mse,
            seed,
        )?;
        let rep = net.fit(x, y, &cfg.train, seed)?;
        Ok((NovicePolicy { net, bounds }, rep))
    }

    /// The action for `state`, clipped to the bounds. A state of the wrong length gives an
    /// all-NaN action (which the arbiter's validation rejects); use [`Self::try_act`] to get
    /// an error instead.
    pub fn act(&self, state: &[f64]) -> Vec<f64> {
        self.try_act(state)
            .unwrap_or_else(|_| vec![f64::NAN; self.act_dim()])
    }

    pub fn try_act(&self, state: &[f64]) -> Result<Vec<f64>, PolicyError> {
        let mut out = vec![0.0; self.act_dim()];
        let mut scratch = Vec::new();
        self.act_into(state, &mut out, &mut scratch)?;
        Ok(out)
    }

    /// Allocation-free variant (after `scratch` has grown once).
    pub fn act_into(
        &self,
        state: &[f64],
        out: &mut [f64],
        scratch: &mut Vec<f64>,
    ) -> Result<(), PolicyError> {
        if state.len() != self.obs_dim() {
            return Err(PolicyError::StateLength {
                expected: self.obs_dim(),
                got: state.len(),
            });
        }
        if out.len() != self.act_dim() {
            return Err(PolicyError::Bounds(format!(
                "output buffer of {} for {} actions",
                out.len(),
                self.act_dim()
            )));
        }
        self.net.forward_into(state, out, scratch);
        self.bounds.clip(out);
        Ok(())
    }

    /// Actions for every column of `x` (`obs x n`), clipped.
    pub fn act_batch(&self, x: &DMatrix<f64>) -> DMatrix<f64> {
        let mut y = self.net.predict_batch(x);
        for mut c in y.column_iter_mut() {
            self.bounds.clip(c.as_mut_slice());
        }
        y
    }

    pub fn obs_dim(&self) -> usize {
        self.net.input_dim()
    }
    pub fn act_dim(&self) -> usize {
        self.net.output_dim()
    }
    pub fn net(&self) -> &Mlp {
        &self.net
    }
    pub fn bounds(&self) -> &ActionBounds {
        &self.bounds
    }

    /// Writes the policy under `prefix`; returns its metadata JSON.
    pub(crate) fn write(&self, w: &mut TensorWriter, prefix: &str) -> Result<String, PolicyError> {
        let meta = PolicyMeta {
            net: self.net.write(w, prefix),
            bounds: self.bounds.to_json(),
        };
        serde_json::to_string(&meta).map_err(|e| PolicyError::Tensor(e.into()))
    }

    pub(crate) fn read(
        r: &TensorReader<'_>,
        prefix: &str,
        meta_json: &str,
    ) -> Result<Self, PolicyError> {
        let meta: PolicyMeta =
            serde_json::from_str(meta_json).map_err(|e| PolicyError::Tensor(e.into()))?;
        let net = Mlp::read(r, prefix, &meta.net)?;
        Self::from_net(net, ActionBounds::from_json(&meta.bounds)?)
    }

    /// A standalone safetensors file holding only the policy (tensors `novice.*`, metadata
    /// key `novice`).
    pub fn to_bytes(&self) -> Result<Vec<u8>, PolicyError> {
        let mut w = TensorWriter::new();
        let meta = self.write(&mut w, "novice")?;
        w.meta("format", "bagger-novice/1".into());
        w.meta("novice", meta);
        Ok(w.to_bytes()?)
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self, PolicyError> {
        let r = TensorReader::new(bytes)?;
        Self::read(&r, "novice", r.meta("novice")?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::rng;

    #[test]
    fn novice_learns_clips_and_round_trips() {
        let mut r = rng::rng_from_key(3);
        let mut d = Dataset::new(2, 2);
        for _ in 0..1500 {
            let s = [
                rng::uniform(&mut r) * 4.0 - 2.0,
                rng::uniform(&mut r) * 4.0 - 2.0,
            ];
            let a = [s[0].sin() * s[1], (s[0] * s[0] - s[1]).tanh()];
            d.push(&s, &a).unwrap();
        }
        let cfg = PolicyConfig {
            hidden: vec![32, 32],
            train: TrainConfig {
                epochs: 200,
                patience: 20,
                ..Default::default()
            },
        };
        let bounds = ActionBounds::new(vec![-1.0, -0.5], vec![1.0, 0.5]).unwrap();
        let (p, _) = NovicePolicy::fit(&d, &cfg, bounds, 5).unwrap();
        let mut err = 0.0;
        let mut n = 0;
        for _ in 0..300 {
            let s = [
                rng::uniform(&mut r) * 3.0 - 1.5,
                rng::uniform(&mut r) * 3.0 - 1.5,
            ];
            let t = [
                (s[0].sin() * s[1]).clamp(-1.0, 1.0),
                (s[0] * s[0] - s[1]).tanh().clamp(-0.5, 0.5),
            ];
            let a = p.act(&s);
            assert!(a[0].abs() <= 1.0 && a[1].abs() <= 0.5);
            err += (a[0] - t[0]).powi(2) + (a[1] - t[1]).powi(2);
            n += 1;
        }
        let rmse = (err / n as f64).sqrt();
        assert!(rmse < 0.08, "held-out rmse {rmse}");
        assert!(p.act(&[1.0]).iter().all(|v| v.is_nan()));
        let bytes = p.to_bytes().unwrap();
        let q = NovicePolicy::from_bytes(&bytes).unwrap();
        assert_eq!(p, q);
        assert_eq!(p.act(&[0.3, -0.2]), q.act(&[0.3, -0.2]));
        assert!(NovicePolicy::from_bytes(&bytes[..40]).is_err());
    }
}
