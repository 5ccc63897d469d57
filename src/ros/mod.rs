//! The ROS 2 layer: node wiring, names and remapping, parameters, diagnostics.
//!
//! ros2-client (on RustDDS) does not parse `--ros-args` nor read `ROS_DOMAIN_ID`; [`args`] and
//! [`params`] do that here, and [`context`] opens the DDS domain the environment names.

pub mod args;
pub mod params;
