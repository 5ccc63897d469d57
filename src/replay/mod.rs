//! Offline replay of MCAP bags through a gate; tau sweeps (split-conformal calibration is
//! [`crate::core::calibrate`], shared with the online arbiter).
//!
//! - [`bag`]: the topics of ROS 2 MCAP bags (the arbiter's recordings and other tools' bags) by
//!   role, read through [`crate::record`].
//! - [`steps`]: control steps assembled from those roles.
//! - [`sweep`]: query rate and miss rate against tau.
//! - [`engine`]: the gate over every step, the summary, comparison with recorded decisions.
//! - [`load`]: the bags of a run and the training sets made from them.

pub mod bag;
pub mod engine;
pub mod load;
pub mod steps;
pub mod sweep;
