//! The MCAP writer: one bag directory, one `.mcap` file per writer, rosbag2 conventions.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use mcap::records::{MessageHeader, Metadata};
use mcap::{WriteOptions, Writer};
use serde::Serialize;

use super::reader::{FileInfo, FileState};
use super::{encode, RecordError};
use crate::msgs::{dependency_definition, RosMessage};

/// The QoS a topic was offered with, as rosbag2 records it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicQos {
    pub reliable: bool,
    pub transient_local: bool,
    pub depth: u32,
}

impl TopicQos {
    /// rosbag2's `offered_qos_profiles` YAML (metadata version 9, as Jazzy writes it).
    pub fn offered_qos_profiles(&self) -> String {
        let zero = "\n    sec: 0\n    nsec: 0";
        format!(
            "- history: keep_last\n  depth: {}\n  reliability: {}\n  durability: {}\n  \
             deadline:{zero}\n  lifespan:{zero}\n  liveliness: automatic\n  \
             liveliness_lease_duration:{zero}\n  avoid_ros_namespace_conventions: false",
            self.depth,
            if self.reliable {
                "reliable"
            } else {
                "best_effort"
            },
            if self.transient_local {
                "transient_local"
            } else {
                "volatile"
            },
        )
    }
}

/// The `ros2msg` schema text of `M`: its `.msg` text, then each dependency the way rosbag2
/// appends it.
pub fn schema_text<M: RosMessage>() -> String {
    let mut s = M::DEFINITION.to_owned();
    for dep in M::DEPENDENCIES {
        s.push('\n');
        s.push_str(&"=".repeat(80));
        s.push_str("\nMSG: ");
        s.push_str(dep);
        s.push('\n');
        s.push_str(dependency_definition(dep).unwrap_or(""));
    }
    s
}

/// The file under the MCAP writer; once the writer is abandoned every call fails, so that
/// nothing (not the mcap writer's drop, not the buffer's) writes to the file again.
struct Guarded {
    file: File,
    dead: Arc<AtomicBool>,
}

impl Guarded {
    fn check(&self) -> std::io::Result<()> {
        if self.dead.load(Ordering::Relaxed) {
            return Err(std::io::Error::other("the recording file was abandoned"));
        }
        Ok(())
    }
}

impl Write for Guarded {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.check()?;
        self.file.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.check()?;
        self.file.flush()
    }
}

impl Seek for Guarded {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.check()?;
        self.file.seek(pos)
    }
}

struct ChannelInfo {
    id: u16,
    type_name: String,
    qos_yaml: String,
    count: u64,
}

/// Writes one MCAP file of a bag directory.
pub struct BagWriter {
    dir: PathBuf,
    file_name: String,
    path: PathBuf,
    writer: Option<Writer<BufWriter<Guarded>>>,
    sync_handle: File,
    dead: Arc<AtomicBool>,
    /// The file's length at the last successful sync: everything before it is durable and ends
    /// on a record boundary.
    synced_len: u64,
    channels: BTreeMap<String, ChannelInfo>,
    schemas: BTreeMap<String, u16>,
    sequence: u32,
    start_ns: Option<u64>,
    end_ns: u64,
    prior: Vec<FileInfo>,
    unsynced: bool,
}

impl BagWriter {
    /// Creates `dir` if needed and opens its next file, `<dir name>_<i>.mcap`, `i` one past the
    /// files already there. `prior` describes those files for `metadata.yaml` (from
    /// [`super::read_bag`] when resuming; empty for a new bag).
    pub fn create(dir: &Path, prior: Vec<FileInfo>) -> Result<BagWriter, RecordError> {
        std::fs::create_dir_all(dir).map_err(|source| RecordError::Dir {
            path: dir.to_owned(),
            source,
        })?;
        let base = dir
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("bag")
            .to_owned();
        let mut index = 0usize;
        let path = loop {
            let candidate = dir.join(format!("{base}_{index}.mcap"));
            if !candidate.exists() {
                break candidate;
            }
            index += 1;
        };
        let io = |source| RecordError::Io {
            path: path.clone(),
            source,
        };
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(io)?;
        match Self::start(dir, path.clone(), file, prior) {
            Ok(w) => Ok(w),
            Err(e) => {
                // No half-written file per failed attempt (a full disk retried once a second).
                let _ = std::fs::remove_file(&path);
                Err(e)
            }
        }
    }

    fn start(
        dir: &Path,
        path: PathBuf,
        file: File,
        prior: Vec<FileInfo>,
    ) -> Result<BagWriter, RecordError> {
        let io = |source| RecordError::Io {
            path: path.clone(),
            source,
        };
        let sync_handle = file.try_clone().map_err(io)?;
        let dead = Arc::new(AtomicBool::new(false));
        let guarded = Guarded {
            file,
            dead: dead.clone(),
        };
        let writer = WriteOptions::new()
            .profile("ros2")
            .library(concat!("bagger ", env!("CARGO_PKG_VERSION")))
            .compression(None)
            .create(BufWriter::new(guarded))?;
        let mut w = BagWriter {
            dir: dir.to_owned(),
            file_name: path
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or_default()
                .to_owned(),
            path,
            writer: Some(writer),
            sync_handle,
            dead,
            synced_len: 0,
            channels: BTreeMap::new(),
            schemas: BTreeMap::new(),
            sequence: 0,
            start_ns: None,
            end_ns: 0,
            prior,
            unsynced: true,
        };
        // The header and magic on disk at once: a reader of a crashed bag sees a valid start.
        if let Err(e) = w.sync() {
            w.abandon();
            return Err(e);
        }
        sync_dir(dir);
        Ok(w)
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Messages written to this file so far.
    pub fn message_count(&self) -> u64 {
        self.channels.values().map(|c| c.count).sum()
    }

    fn channel<M: RosMessage>(&mut self, topic: &str, qos: &TopicQos) -> Result<u16, RecordError> {
        if let Some(c) = self.channels.get(topic) {
            return Ok(c.id);
        }
        let w = self.writer.as_mut().ok_or(RecordError::Closed)?;
        let type_name = M::type_name();
        let schema_id = match self.schemas.get(&type_name) {
            Some(id) => *id,
            None => {
                let id = w.add_schema(&type_name, "ros2msg", schema_text::<M>().as_bytes())?;
                self.schemas.insert(type_name.clone(), id);
                id
            }
        };
        let qos_yaml = qos.offered_qos_profiles();
        let mut meta = BTreeMap::new();
        meta.insert("offered_qos_profiles".to_owned(), qos_yaml.clone());
        let id = w.add_channel(schema_id, topic, "cdr", &meta)?;
        self.channels.insert(
            topic.to_owned(),
            ChannelInfo {
                id,
                type_name,
                qos_yaml,
                count: 0,
            },
        );
        Ok(id)
    }

    /// Appends one message (not yet durable: see [`sync`](Self::sync)). `log_time_ns` is when it
    /// was received or made, `publish_time_ns` its header stamp.
    pub fn write<M: RosMessage>(
        &mut self,
        topic: &str,
        qos: &TopicQos,
        msg: &M,
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), RecordError> {
        let data = encode(msg)?;
        let channel_id = self.channel::<M>(topic, qos)?;
        let sequence = self.sequence;
        let w = self.writer.as_mut().ok_or(RecordError::Closed)?;
        w.write_to_known_channel(
            &MessageHeader {
                channel_id,
                sequence,
                log_time: log_time_ns,
                publish_time: publish_time_ns,
            },
            &data,
        )?;
        self.sequence = self.sequence.wrapping_add(1);
        if let Some(c) = self.channels.get_mut(topic) {
            c.count += 1;
        }
        self.start_ns = Some(self.start_ns.map_or(log_time_ns, |s| s.min(log_time_ns)));
        self.end_ns = self.end_ns.max(log_time_ns);
        self.unsynced = true;
        Ok(())
    }

    /// Makes everything written so far durable: finishes the open chunk, flushes, fsyncs.
    pub fn sync(&mut self) -> Result<(), RecordError> {
        if !self.unsynced {
            return Ok(());
        }
        let w = self.writer.as_mut().ok_or(RecordError::Closed)?;
        w.flush()?;
        let io = |source| RecordError::Io {
            path: self.path.clone(),
            source,
        };
        self.sync_handle.sync_data().map_err(io)?;
        self.synced_len = self.sync_handle.metadata().map_err(io)?.len();
        self.unsynced = false;
        Ok(())
    }

    /// Gives the file up after a failed write or sync: nothing more is written to it, and it is
    /// cut back (where the file system lets it) to its last sync, so that it ends on a complete
    /// record and holds nothing that was not acknowledged. It stays a cut-off file; the reader
    /// reads it, `bagger recover` completes it. Returns the file's name.
    pub fn abandon(mut self) -> String {
        self.dead.store(true, Ordering::Relaxed);
        drop(self.writer.take()); // its finish() fails on the dead file: no write
        if self.synced_len > 0 {
            let cut = self
                .sync_handle
                .set_len(self.synced_len)
                .and_then(|_| self.sync_handle.sync_data());
            if let Err(e) = cut {
                log::debug!("cutting {} back to its last sync: {e}", self.path.display());
            }
        }
        self.file_name.clone()
    }

    fn this_file_info(&self) -> FileInfo {
        FileInfo {
            path: self.file_name.clone(),
            start_ns: self.start_ns.unwrap_or(0),
            end_ns: self.end_ns,
            topics: self
                .channels
                .iter()
                .map(|(t, c)| {
                    (
                        t.clone(),
                        (c.type_name.clone(), c.qos_yaml.clone(), c.count),
                    )
                })
                .collect(),
            truncated: false,
            state: FileState::Complete,
        }
    }

    /// Writes `metadata.yaml` for the whole bag (the earlier files and this one), atomically.
    pub fn write_metadata_yaml(&self) -> Result<(), RecordError> {
        let mut files = self.prior.clone();
        files.push(self.this_file_info());
        write_bag_metadata(&self.dir, &files).map(|_| ())
    }

    /// Ends the file: the `rosbag2` metadata record, the summary (with Statistics), the footer;
    /// then `metadata.yaml`.
    pub fn close(&mut self) -> Result<(), RecordError> {
        let mut w = self.writer.take().ok_or(RecordError::Closed)?;
        finish_rosbag2(&mut w, &self.this_file_info())?;
        let mut inner = w.into_inner();
        inner.flush().map_err(|source| RecordError::Io {
            path: self.path.clone(),
            source,
        })?;
        self.sync_handle
            .sync_all()
            .map_err(|source| RecordError::Io {
                path: self.path.clone(),
                source,
            })?;
        self.write_metadata_yaml()
    }
}

impl Drop for BagWriter {
    fn drop(&mut self) {
        if self.writer.is_some() {
            if let Err(e) = self.close() {
                log::error!("closing {}: {e}", self.path.display());
            }
        }
    }
}

#[derive(Serialize)]
struct Nanos {
    nanoseconds: u64,
}
#[derive(Serialize)]
struct Since {
    nanoseconds_since_epoch: u64,
}
#[derive(Serialize)]
struct TopicMetadata {
    name: String,
    #[serde(rename = "type")]
    type_name: String,
    serialization_format: &'static str,
    offered_qos_profiles: String,
    type_description_hash: &'static str,
}
#[derive(Serialize)]
struct TopicWithCount {
    topic_metadata: TopicMetadata,
    message_count: u64,
}
#[derive(Serialize)]
struct FileEntry {
    path: String,
    starting_time: Since,
    duration: Nanos,
    message_count: u64,
}
#[derive(Serialize)]
struct BagInfo {
    version: u32,
    storage_identifier: &'static str,
    duration: Nanos,
    starting_time: Since,
    message_count: u64,
    topics_with_message_count: Vec<TopicWithCount>,
    compression_format: &'static str,
    compression_mode: &'static str,
    relative_file_paths: Vec<String>,
    files: Vec<FileEntry>,
    custom_data: BTreeMap<String, String>,
    ros_distro: &'static str,
}
#[derive(Serialize)]
struct MetadataFile {
    rosbag2_bagfile_information: BagInfo,
}

/// Writes `metadata.yaml` (rosbag2, version 9) for `files`, atomically (a temporary file,
/// fsynced, renamed), unless it already says exactly that. Returns whether it was written.
pub fn write_bag_metadata(dir: &Path, files: &[FileInfo]) -> Result<bool, RecordError> {
    let yaml = bag_metadata_yaml(files);
    let fin = dir.join("metadata.yaml");
    if std::fs::read_to_string(&fin).is_ok_and(|old| old == yaml) {
        return Ok(false);
    }
    let tmp = dir.join(".metadata.yaml.tmp");
    let io = |source| RecordError::Io {
        path: fin.clone(),
        source,
    };
    let mut f = File::create(&tmp).map_err(io)?;
    f.write_all(yaml.as_bytes()).map_err(io)?;
    f.sync_data().map_err(io)?;
    std::fs::rename(&tmp, &fin).map_err(io)?;
    sync_dir(dir);
    Ok(true)
}

/// fsyncs a directory so that a rename in it is durable (best effort: not every file system
/// lets a directory be opened for that).
/// Ends an MCAP file as rosbag2 does: the `rosbag2` metadata record (this file's
/// `serialized_metadata`, `ROS_DISTRO`), then the summary and the footer.
pub(crate) fn finish_rosbag2<W: std::io::Write + std::io::Seek>(
    w: &mut Writer<W>,
    info: &FileInfo,
) -> Result<(), RecordError> {
    let mut meta = BTreeMap::new();
    meta.insert(
        "serialized_metadata".to_owned(),
        bag_metadata_yaml(std::slice::from_ref(info)),
    );
    meta.insert("ROS_DISTRO".to_owned(), "jazzy".to_owned());
    w.write_metadata(&Metadata {
        name: "rosbag2".to_owned(),
        metadata: meta,
    })?;
    w.finish()?;
    Ok(())
}

pub(crate) fn sync_dir(dir: &Path) {
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
}

/// rosbag2's `metadata.yaml` (version 9) for the given files.
pub(crate) fn bag_metadata_yaml(files: &[FileInfo]) -> String {
    let mut topics: BTreeMap<String, (String, String, u64)> = BTreeMap::new();
    for f in files {
        for (t, (ty, qos, n)) in &f.topics {
            let e = topics
                .entry(t.clone())
                .or_insert_with(|| (ty.clone(), qos.clone(), 0));
            e.2 += n;
        }
    }
    let count = |f: &FileInfo| f.topics.values().map(|t| t.2).sum::<u64>();
    let nonempty: Vec<&FileInfo> = files.iter().filter(|f| count(f) > 0).collect();
    let start = nonempty.iter().map(|f| f.start_ns).min().unwrap_or(0);
    let end = nonempty.iter().map(|f| f.end_ns).max().unwrap_or(0);
    let info = BagInfo {
        version: 9,
        storage_identifier: "mcap",
        duration: Nanos {
            nanoseconds: end.saturating_sub(start),
        },
        starting_time: Since {
            nanoseconds_since_epoch: start,
        },
        message_count: files.iter().map(count).sum(),
        topics_with_message_count: topics
            .into_iter()
            .map(|(name, (type_name, qos, n))| TopicWithCount {
                topic_metadata: TopicMetadata {
                    name,
                    type_name,
                    serialization_format: "cdr",
                    offered_qos_profiles: qos,
                    type_description_hash: "",
                },
                message_count: n,
            })
            .collect(),
        compression_format: "",
        compression_mode: "",
        relative_file_paths: files.iter().map(|f| f.path.clone()).collect(),
        files: files
            .iter()
            .map(|f| FileEntry {
                path: f.path.clone(),
                starting_time: Since {
                    nanoseconds_since_epoch: f.start_ns,
                },
                duration: Nanos {
                    nanoseconds: f.end_ns.saturating_sub(f.start_ns),
                },
                message_count: count(f),
            })
            .collect(),
        custom_data: BTreeMap::new(),
        ros_distro: "jazzy",
    };
    serde_yaml::to_string(&MetadataFile {
        rosbag2_bagfile_information: info,
    })
    .unwrap_or_default()
}
