//! Writing a replay's decisions as a ROS 2 MCAP file (profile `ros2`, ros2msg schema, CDR), so it
//! opens beside the input bag in Foxglove or `ros2 bag`.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use crate::msgs::{Decision, RosMessage};
use crate::replay::bag::{encode_cdr, ros2msg_schema};

/// A fault writing the decisions file.
#[derive(Debug, thiserror::Error)]
pub enum OutError {
    #[error("{path}: cannot write: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: MCAP: {detail}")]
    Mcap { path: String, detail: String },
}

/// Writes Decision messages to one MCAP file.
pub struct DecisionWriter {
    path: PathBuf,
    w: mcap::Writer<BufWriter<File>>,
    channel: u16,
    seq: u32,
}

impl DecisionWriter {
    /// Creates `path` with one channel, `topic`, of type bagger_msgs/msg/Decision.
    pub fn create(path: &Path, topic: &str) -> Result<Self, OutError> {
        let p = path.display().to_string();
        let mcap_err = |e: mcap::McapError| OutError::Mcap {
            path: p.clone(),
            detail: e.to_string(),
        };
        let f = File::create(path).map_err(|source| OutError::Io {
            path: p.clone(),
            source,
        })?;
        let mut w = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("bagger replay ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(f))
            .map_err(mcap_err)?;
        let schema = ros2msg_schema::<Decision>();
        let sid = w
            .add_schema(&Decision::type_name(), "ros2msg", schema.as_bytes())
            .map_err(mcap_err)?;
        let channel = w
            .add_channel(sid, topic, "cdr", &BTreeMap::new())
            .map_err(mcap_err)?;
        Ok(DecisionWriter {
            path: path.to_owned(),
            w,
            channel,
            seq: 0,
        })
    }

    /// Appends one decision at `log_time` (ns); its header stamp is the publish time.
    pub fn write(&mut self, d: &Decision, log_time: u64) -> Result<(), OutError> {
        let data = encode_cdr(d).map_err(|e| OutError::Mcap {
            path: self.path.display().to_string(),
            detail: e.to_string(),
        })?;
        self.seq = self.seq.wrapping_add(1);
        self.w
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: self.channel,
                    sequence: self.seq,
                    log_time,
                    publish_time: d.header.stamp.as_nanos(),
                },
                &data,
            )
            .map_err(|e| OutError::Mcap {
                path: self.path.display().to_string(),
                detail: e.to_string(),
            })
    }

    /// Writes the summary and footer.
    pub fn finish(mut self) -> Result<(), OutError> {
        let p = self.path.display().to_string();
        self.w.finish().map_err(|e| OutError::Mcap {
            path: p,
            detail: e.to_string(),
        })?;
        Ok(())
    }
}
