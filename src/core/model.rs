//! A versioned model: the novice, its error predictor and (for SafeDAgger) a safety
//! classifier, stored as one safetensors file. Tensors are named `novice.*`, `psi.*`,
//! `safety.*`; the metadata holds `format`, `version` and one JSON document per part
//! (architecture, normalisation constants' shapes, predictor kind and settings).

use std::path::Path;

use super::novelty::NoveltyPrior;
use super::policy::{NovicePolicy, PolicyError};
use super::predictor::{Predictor, PredictorError};
use super::safety::SafetyClassifier;
use super::tensors::{TensorError, TensorReader, TensorWriter};

pub const FORMAT: &str = "bagger-model/1";

/// Errors of model files.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("io: {0}")]
    Io(#[from] std::io::Error),
    #[error("file: {0}")]
    Tensor(#[from] TensorError),
    #[error("novice: {0}")]
    Policy(#[from] PolicyError),
    #[error("predictor: {0}")]
    Predictor(#[from] PredictorError),
    #[error("not a bagger model (format {0:?})")]
    Format(String),
    #[error("inconsistent model: {0}")]
    Inconsistent(String),
}

/// What the arbiter swaps atomically (as `Arc<Model>`).
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    pub version: u64,
    pub novice: NovicePolicy,
    pub predictor: Option<Predictor>,
    pub safety: Option<SafetyClassifier>,
    /// Inflates psi's sigma away from D (off unless configured).
    pub novelty: Option<NoveltyPrior>,
}

impl Model {
    pub fn to_bytes(&self) -> Result<Vec<u8>, ModelError> {
        let mut w = TensorWriter::new();
        w.meta("format", FORMAT.into());
        w.meta("version", self.version.to_string());
        let nm = self.novice.write(&mut w, "novice")?;
        w.meta("novice", nm);
        if let Some(p) = &self.predictor {
            let pm = p.write(&mut w, "psi")?;
            w.meta("predictor", pm);
        }
        if let Some(s) = &self.safety {
            let sm = s.write(&mut w, "safety")?;
            w.meta("safety", sm);
        }
        if let Some(n) = &self.novelty {
            let nm = n.write(&mut w, "novelty");
            w.meta("novelty", nm);
        }
        Ok(w.to_bytes()?)
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self, ModelError> {
        let r = TensorReader::new(bytes)?;
        let format = r.meta("format").unwrap_or("");
        if format != FORMAT {
            return Err(ModelError::Format(format.to_string()));
        }
        let version: u64 = r
            .meta("version")?
            .parse()
            .map_err(|_| ModelError::Format("version is not an unsigned integer".into()))?;
        let novice = NovicePolicy::read(&r, "novice", r.meta("novice")?)?;
        let predictor = match r.meta("predictor") {
            Ok(m) => Some(Predictor::read(&r, "psi", m)?),
            Err(_) => None,
        };
        let safety = match r.meta("safety") {
            Ok(m) => Some(SafetyClassifier::read(&r, "safety", m)?),
            Err(_) => None,
        };
        let d = novice.obs_dim();
        let novelty = match r.meta("novelty") {
            Ok(_) => Some(NoveltyPrior::read(&r, "novelty", d)?),
            Err(_) => None,
        };
        if let Some(p) = &predictor {
            use super::predictor::ErrorPredictor;
            if p.input_dim() != d {
                return Err(ModelError::Inconsistent(format!(
                    "predictor takes {}-d states, novice {d}-d",
                    p.input_dim()
                )));
            }
        }
        if let Some(s) = &safety {
            if s.input_dim() != d {
                return Err(ModelError::Inconsistent(format!(
                    "classifier takes {}-d states, novice {d}-d",
                    s.input_dim()
                )));
            }
        }
        Ok(Model {
            version,
            novice,
            predictor,
            safety,
            novelty,
        })
    }

    /// Writes atomically: to a temporary file beside `path`, fsync, then rename.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), ModelError> {
        use std::io::Write;
        let path = path.as_ref();
        let bytes = self.to_bytes()?;
        let tmp = path.with_extension("tmp-write");
        {
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(&bytes)?;
            f.sync_all()?;
        }
        std::fs::rename(&tmp, path)?;
        Ok(())
    }

    pub fn load(path: impl AsRef<Path>) -> Result<Self, ModelError> {
        Self::from_bytes(&std::fs::read(path)?)
    }

    /// psi's estimate in `state`, with the novelty prior applied when the model has one.
    pub fn estimate(
        &self,
        predictor: &Predictor,
        state: &[f64],
        key: u64,
    ) -> super::predictor::ErrorEstimate {
        use super::predictor::ErrorPredictor;
        let est = predictor.predict(state, key);
        match &self.novelty {
            Some(n) => n.inflate(est, state),
            None => est,
        }
    }

    pub fn obs_dim(&self) -> usize {
        self.novice.obs_dim()
    }
    pub fn act_dim(&self) -> usize {
        self.novice.act_dim()
    }
}
