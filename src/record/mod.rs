//! ROS 2 MCAP recording of queries and decisions, and reading them back.
//!
//! The files follow rosbag2's MCAP storage plugin, so that the ROS tools (and `mcap`,
//! `mcap-ros2-support`, `rosbags`) read them:
//!
//! - a bag is a directory holding `<name>_<i>.mcap` files and a `metadata.yaml`;
//! - header profile `ros2`; one schema per message type, encoding `ros2msg`, whose text is the
//!   `.msg` file with each dependency appended as rosbag2 does (`\n`, 80 `=`, `\nMSG: pkg/Name\n`,
//!   its text);
//! - message encoding `cdr`: the 4-byte encapsulation header `00 01 00 00` (CDR, little endian)
//!   then the CDR body;
//! - each channel carries `offered_qos_profiles` (rosbag2's YAML) in its metadata;
//! - on close: the `rosbag2` metadata record (`serialized_metadata`, `ROS_DISTRO`) and the summary
//!   with its Statistics record.
//!
//! Durability: [`BagWriter::sync`] finishes the open chunk and fsyncs the file; the arbiter calls
//! it after each query and before the Decision that acknowledges the query is published. The
//! reader ([`read_bag`], [`resume`]) takes every complete record of a file cut off by a crash
//! and stops at a chunk whose CRC does not match; [`recover_bag`] (`bagger recover`) rewrites
//! such files as complete MCAP files that the seeking readers open.
//!
//! This is the crate's one MCAP reading layer: replay (`replay::bag`) reads its files through
//! [`scan_bytes`] and decodes through [`decode`].

mod cdr;
mod reader;
mod recover;
mod writer;

pub use cdr::{decode, encode, CdrError, CDR_LE_HEADER};
pub use reader::{
    bag_files, read_bag, read_file, read_queries, resume, scan_bytes, scan_contents, scan_file,
    BagContents, Damage, FileInfo, FileReport, FileScan, FileState, RecordedMessage, Resume,
    SchemaRecord, EPISODE_TOPIC,
};
pub use recover::{recover_bag, recover_file, FileRecovery, Recovery};
pub use writer::{schema_text, write_bag_metadata, BagWriter, TopicQos};

use std::path::PathBuf;

use thiserror::Error;

/// The topic name queries are recorded under (relative names are resolved by the node).
pub const QUERIES_TOPIC: &str = "queries";

/// Errors of the recorder and the reader.
#[derive(Debug, Error)]
pub enum RecordError {
    #[error("recording directory {path}: {source}")]
    Dir {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("recording file {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("CDR: {0}")]
    Cdr(#[from] CdrError),
    #[error("{topic} holds {found}, not {expected}")]
    WrongType {
        topic: String,
        found: String,
        expected: String,
    },
    #[error("the writer was already closed")]
    Closed,
    #[error("{path}: {reason}")]
    Corrupt { path: PathBuf, reason: String },
}
