//! The fleet (issue 15): many robots, few experts, one learner.

pub mod allocator;
pub mod allocator_dds;
