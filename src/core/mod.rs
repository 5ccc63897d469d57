//! The algorithm core (BAgger): no ROS types in here.
//!
//! - [`rng`]: seeded randomness; [`rng::step_key`] keys every per-step random draw.
//! - [`dataset`]: the aggregated data set D (append-only).
//! - [`dense`]: the small dense products the MLP trains with (fixed summation order).
//! - [`nn`]: the MLP (ReLU, dropout, L2, minibatch training with early stopping).
//! - [`standardize`]: per-feature standardisation, stored with the models.
//! - [`adam`]: the Adam optimiser the networks train with.
//! - [`optim`]: a box-constrained L-BFGS (the GP hyperparameter search).
//! - [`policy`]: the novice.
//! - [`predictor`]: error predictors psi (MC dropout, exact / sparse GP, ensemble).
//! - [`novelty`]: the novelty prior (a state far from D is unsafe), optional.
//! - [`safety`]: SafeDAgger's classifier.
//! - [`gate`]: BAgger, DAgger, SafeDAgger, expert-only, novice-only.
//! - [`learner`]: retraining between episodes.
//! - [`calibrate`]: split-conformal `k` for a target miss rate.
//! - [`kmode`]: the k controller: fixed `k`, or split-conformal `k` after every retrain.
//! - [`linalg`]: blocked Cholesky, triangular solves and inverses for the GPs.
//! - [`model`]: versioned models and their safetensors files.

pub mod adam;
pub mod calibrate;
pub mod dataset;
pub mod dense;
pub mod gate;
pub mod kmode;
pub mod learner;
pub mod linalg;
pub mod model;
pub mod nn;
pub mod novelty;
pub mod optim;
pub mod policy;
pub mod predictor;
pub mod rng;
pub mod safety;
pub mod standardize;
pub mod tensors;

pub use dataset::{DataError, Dataset};
pub use gate::{build_gate, Actor, Gate, GateConfig, GateDecision, GateKind, Reason, StepInput};
pub use learner::{LearnError, Learner, LearnerConfig, TrainReport};
pub use model::{Model, ModelError};
pub use policy::NovicePolicy;
pub use predictor::{ErrorEstimate, ErrorPredictor, Predictor, PredictorConfig};
pub use safety::SafetyClassifier;
