//! The k controller moved to [`crate::core::kmode`] (it is about retraining, not per-step
//! arbitration); this re-export keeps `ros/arbiter_node.rs` building until its restructure
//! imports `crate::core::kmode` directly, then this file goes.

pub use crate::core::kmode::*;
