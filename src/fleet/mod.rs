//! The fleet (issue 15, docs/fleet contract): N robots' arbiters, K experts shared by them, and
//! one learner for them all.
//!
//! - [`learner_node`]: `bagger learner` as a DDS-free type: the fleet's D (recorded to MCAP,
//!   resumable), deduplicated by (robot, seq), the lockstep rounds, one model for the fleet.
//! - [`learner_params`]: its parameters (the task's arbiter parameters plus `robots` and
//!   `retrain_period_ms`).
//! - [`client`]: the arbiter's side (`learner: fleet`): numbered queries kept until the
//!   learner acknowledges them, the round wait at an episode END, the learner's model.
//! - [`learner_dds`]: the thin DDS wrapper of the learner.
//! - [`allocator`]: `bagger allocator` as a DDS-free type (K experts for N robots, priorities);
//!   [`allocator_dds`]: its DDS wrapper.
//!
//! Topics (absolute, reliable): `/fleet/queries` (FleetQuery, keep last 1000),
//! `/fleet/progress` (FleetProgress, keep last 100), `/fleet/ack` (FleetAck, latched),
//! `/fleet/model` (FleetModel, latched).

pub mod allocator;
pub mod allocator_dds;
pub mod arbiter_dds;
pub mod client;
pub mod learner_dds;
pub mod learner_node;
pub mod learner_params;

/// `/fleet/queries`.
pub const QUERIES_TOPIC: &str = "/fleet/queries";
/// `/fleet/progress`.
pub const PROGRESS_TOPIC: &str = "/fleet/progress";
/// `/fleet/ack`.
pub const ACK_TOPIC: &str = "/fleet/ack";
/// `/fleet/model`.
pub const MODEL_TOPIC: &str = "/fleet/model";
/// History depth of `/fleet/queries`.
pub const QUERIES_DEPTH: usize = 1000;
/// History depth of `/fleet/progress`.
pub const PROGRESS_DEPTH: usize = 100;
