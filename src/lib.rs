//! bagger: a runtime safety arbiter between a learning controller (the novice) and a trusted
//! one (the expert), after BAgger (Cronrath et al.).
//!
//! - [`core`]: the algorithm: networks, novice policy, Bayesian error predictors, gates, learner,
//!   model files. No ROS types.
//! - [`msgs`]: serde mirrors of `msg/` and of the standard messages bagger reads and writes.
//! - [`record`]: ROS 2 MCAP recording of queries and decisions, and reading them back.
//! - [`arbiter`]: the per-step arbitration logic (matching inputs to steps, validation, fallback,
//!   counters), independent of DDS.
//! - [`ros`]: the ROS 2 layer: node wiring, names and remapping, parameters, diagnostics.
//! - [`replay`]: the gate and the learner run offline over MCAP bags; tau calibration.
//! - [`security`]: DDS Security (the ROS security environment, enclaves, keystore creation).

pub mod arbiter;
pub mod core;
pub mod fleet;
pub mod msgs;
pub mod record;
pub mod replay;
pub mod ros;
pub mod security;
