//! SafeDAgger's safety classifier: a sigmoid MLP predicting whether the novice's error at a
//! state exceeds `tau_safe` (Zhang & Cho). Trained first on expert demonstrations, then on D.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::nn::{sigmoid, Loss, Mlp, MlpMeta, MlpSpec, NnError, TrainConfig};
use super::tensors::{TensorError, TensorReader, TensorWriter};

/// Settings of the classifier.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SafetyConfig {
    /// A state is labelled unsafe when the novice's error there exceeds this.
    pub tau_safe: f64,
    pub hidden: Vec<usize>,
    pub train: TrainConfig,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig {
            tau_safe: 0.15,
            hidden: vec![16, 16],
            train: TrainConfig {
                l2: 1e-3,
                ..TrainConfig::default()
            },
        }
    }
}

/// P(error > tau_safe | state).
#[derive(Debug, Clone, PartialEq)]
pub struct SafetyClassifier {
    net: Mlp,
    tau_safe: f64,
}

#[derive(Serialize, Deserialize)]
struct SafetyMeta {
    net: MlpMeta,
    tau_safe: f64,
}

impl SafetyClassifier {
    /// Trains on states `x` (`d x n`) and the novice's errors there.
    pub fn fit(
        cfg: &SafetyConfig,
        x: &DMatrix<f64>,
        errors: &[f64],
        seed: u64,
    ) -> Result<Self, NnError> {
        if x.ncols() != errors.len() {
            return Err(NnError::Shape(format!(
                "{} states, {} errors",
                x.ncols(),
                errors.len()
            )));
        }
        let y = DMatrix::from_iterator(
            1,
            errors.len(),
            errors
                .iter()
                .map(|e| if *e > cfg.tau_safe { 1.0 } else { 0.0 }),
        );
        let mut net = Mlp::new(
            MlpSpec::new(x.nrows(), &cfg.hidden, 1, 0.0),
            Loss::Logistic,
            seed,
        )?;
        net.fit(x, &y, &cfg.train, seed)?;
        Ok(SafetyClassifier {
            net,
            tau_safe: cfg.tau_safe,
        })
    }

    /// Probability that the novice is unsafe at `state` (NaN for a wrong-length state).
    pub fn prob_unsafe(&self, state: &[f64]) -> f64 {
        if state.len() != self.net.input_dim() {
            return f64::NAN;
        }
        let mut out = [0.0];
        let mut scratch = Vec::new();
        self.net.forward_into(state, &mut out, &mut scratch);
        sigmoid(out[0])
    }

    pub fn tau_safe(&self) -> f64 {
        self.tau_safe
    }
    pub fn input_dim(&self) -> usize {
        self.net.input_dim()
    }
    pub fn net(&self) -> &Mlp {
        &self.net
    }

    pub(crate) fn write(&self, w: &mut TensorWriter, prefix: &str) -> Result<String, TensorError> {
        Ok(serde_json::to_string(&SafetyMeta {
            net: self.net.write(w, prefix),
            tau_safe: self.tau_safe,
        })?)
    }

    pub(crate) fn read(
        r: &TensorReader<'_>,
        prefix: &str,
        meta: &str,
    ) -> Result<Self, TensorError> {
        let m: SafetyMeta = serde_json::from_str(meta)?;
        if m.net.loss != Loss::Logistic || !m.tau_safe.is_finite() {
            return Err(TensorError::Metadata(
                "safety classifier must be logistic with a finite tau_safe".into(),
            ));
        }
        Ok(SafetyClassifier {
            net: Mlp::read(r, prefix, &m.net)?,
            tau_safe: m.tau_safe,
        })
    }
}
