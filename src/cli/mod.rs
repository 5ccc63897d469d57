//! The subcommands of the `bagger` binary, one module each.
pub mod arbiter;
pub mod novice;
pub mod replay;
pub mod train;
