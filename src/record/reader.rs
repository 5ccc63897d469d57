//! Reading bags back, including files cut off by a crash or damaged on disk.
//!
//! Every file is walked record by record from its start ([`scan_file`]): the reader keeps each
//! complete record, checks every chunk's CRC (mcap 0.26's `MessageStream` checks them only with
//! `Options::ValidateChunkCrcs`, and then only after it has yielded the chunk's messages, so the
//! walk here buffers a chunk's records and keeps them only when the whole chunk is good), and
//! stops at the first record that is cut off (a crash) or damaged (a bad chunk).

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};

use mcap::records::{self, MessageHeader, Record};

use super::{decode, RecordError, QUERIES_TOPIC};
use crate::msgs::{EpisodeEvent, QueriedSample, RosMessage};

/// The topic name episode events are recorded under (relative names are resolved by the node).
pub const EPISODE_TOPIC: &str = "episode";

/// One message read from a bag.
#[derive(Debug, Clone)]
pub struct RecordedMessage {
    pub topic: String,
    /// Schema name, e.g. `bagger_msgs/msg/QueriedSample`.
    pub type_name: String,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    /// The CDR bytes with their encapsulation header.
    pub data: Vec<u8>,
}

impl RecordedMessage {
    /// Decodes the message as `M` (checking the type name).
    pub fn decode<M: RosMessage>(&self) -> Result<M, RecordError> {
        if self.type_name != M::type_name() {
            return Err(RecordError::WrongType {
                topic: self.topic.clone(),
                found: self.type_name.clone(),
                expected: M::type_name(),
            });
        }
        Ok(decode(&self.data)?)
    }

    /// On the topic whose relative name is `relative` (after any namespace), of type `M`.
    fn is<M: RosMessage>(&self, relative: &str) -> bool {
        self.type_name == M::type_name()
            && (self.topic == relative || self.topic.ends_with(&format!("/{relative}")))
    }
}

/// How a file of a bag ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileState {
    /// Data end, summary, footer and end magic: closed properly.
    Complete,
    /// It ends before its footer (a crash, a full disk): every complete record was read.
    CutOff,
    /// A chunk whose CRC does not match (or a record that does not parse) starts at byte
    /// `offset`; reading stopped there.
    BadChunk { offset: u64 },
}

/// What one file of a bag holds, for `metadata.yaml`.
#[derive(Debug, Clone, PartialEq)]
pub struct FileInfo {
    /// File name relative to the bag directory.
    pub path: String,
    pub start_ns: u64,
    pub end_ns: u64,
    /// topic -> (type, offered_qos_profiles, count).
    pub topics: BTreeMap<String, (String, String, u64)>,
    /// `state` is not `Complete`: only the complete, valid records before the damage were read.
    pub truncated: bool,
    pub state: FileState,
}

/// A schema record as found in a file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SchemaRecord {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

/// Why a walk stopped at (or skipped) a record: the first damage met.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Damage {
    /// A record, a chunk's contents or a chunk's CRC that mcap does not accept.
    #[error("{0}")]
    Unreadable(String),
    /// A channel that names a schema the file does not define before it.
    #[error("missing schema: channel '{topic}' refers to schema id {schema_id}, which is not in the file")]
    MissingSchema { topic: String, schema_id: u16 },
    /// A message on a channel the file does not define before it.
    #[error("a message refers to unknown channel {0}")]
    UnknownChannel(u16),
    /// A schema or channel id defined twice, differently.
    #[error("{what} {id} is defined twice, differently")]
    Redefined { what: &'static str, id: u16 },
}

/// Everything one walk over a file found (what `bagger recover` copies).
#[derive(Debug, Clone)]
pub struct FileScan {
    pub state: FileState,
    /// The file has its data end, and ends with the magic (whatever happened before).
    pub ended: bool,
    pub schemas: BTreeMap<u16, SchemaRecord>,
    pub channels: BTreeMap<u16, records::Channel>,
    /// Every message of a complete, valid record, in file order.
    pub messages: Vec<(MessageHeader, Vec<u8>)>,
    /// Metadata records of the data section (e.g. `rosbag2`).
    pub metadata: Vec<records::Metadata>,
    /// Byte offsets of the bad chunks met (at most one unless reading on past them).
    pub bad_chunks: Vec<u64>,
    /// What was wrong at the first of `bad_chunks`.
    pub damage: Option<Damage>,
}

impl FileScan {
    fn empty() -> FileScan {
        FileScan {
            state: FileState::CutOff,
            ended: false,
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            messages: Vec::new(),
            metadata: Vec::new(),
            bad_chunks: Vec::new(),
            damage: None,
        }
    }
}

const RECORD_PREFIX: usize = 9; // opcode + u64 length

/// Walks an MCAP file's records from its start. A cut-off record ends the walk (`CutOff`); a
/// chunk with a bad CRC (or any record that does not parse or contradicts an earlier one) ends
/// it too (`BadChunk`), unless `read_past_bad_chunks`: then it is skipped and the walk goes on
/// when the record's framing (its length) leaves a next record. `Err` when the bytes are not an
/// MCAP file at all.
pub fn scan_bytes(buf: &[u8], read_past_bad_chunks: bool) -> Result<FileScan, String> {
    let mut scan = FileScan::empty();
    let magic = mcap::MAGIC;
    if buf.len() < magic.len() {
        if magic.starts_with(buf) {
            return Ok(scan); // cut off inside the magic
        }
        return Err("not an MCAP file (no magic)".into());
    }
    if &buf[..magic.len()] != magic {
        return Err("not an MCAP file (no magic)".into());
    }
    let mut pos = magic.len();
    while buf.len() - pos >= RECORD_PREFIX {
        let opcode = buf[pos];
        let mut len_bytes = [0u8; 8];
        len_bytes.copy_from_slice(&buf[pos + 1..pos + RECORD_PREFIX]);
        let len = u64::from_le_bytes(len_bytes);
        let body_start = pos + RECORD_PREFIX;
        if len > (buf.len() - body_start) as u64 {
            break; // cut off in the body (or a chunk still open: its length is a placeholder)
        }
        let body = &buf[body_start..body_start + len as usize];
        let offset = pos as u64;
        pos = body_start + len as usize;
        let taken = match mcap::parse_record(opcode, body) {
            Ok(Record::DataEnd(_)) => {
                scan.ended = buf.len() >= pos + magic.len() && buf.ends_with(magic);
                if scan.ended && scan.bad_chunks.is_empty() {
                    scan.state = FileState::Complete;
                }
                return Ok(scan);
            }
            Ok(Record::Chunk { header, data }) => take_chunk(&mut scan, header, &data),
            Ok(rec) => take(&mut scan, rec),
            Err(e) => Err(Damage::Unreadable(e.to_string())),
        };
        if let Err(damage) = taken {
            if scan.bad_chunks.is_empty() {
                scan.state = FileState::BadChunk { offset };
                scan.damage = Some(damage);
            }
            scan.bad_chunks.push(offset);
            if !read_past_bad_chunks {
                return Ok(scan);
            }
        }
    }
    Ok(scan) // no data end: cut off
}

/// Reads a chunk's records and keeps them only when the whole chunk reads and its CRC matches.
fn take_chunk(
    scan: &mut FileScan,
    header: records::ChunkHeader,
    data: &[u8],
) -> Result<(), Damage> {
    if header.uncompressed_crc == 0 {
        // A CRC of 0 means "not computed" to MCAP readers; bagger's writer always computes it.
        log::warn!("a chunk without a CRC: its contents are not checked");
    }
    let reader = mcap::read::ChunkReader::new(header, data)
        .map_err(|e| Damage::Unreadable(e.to_string()))?;
    let mut staged = FileScan {
        schemas: scan.schemas.clone(),
        channels: scan.channels.clone(),
        ..FileScan::empty()
    };
    for r in reader {
        take(
            &mut staged,
            r.map_err(|e| Damage::Unreadable(e.to_string()))?,
        )?;
    }
    scan.schemas = staged.schemas;
    scan.channels = staged.channels;
    scan.metadata.extend(staged.metadata);
    scan.messages.extend(staged.messages);
    Ok(())
}

/// Takes one record. `Err`: it contradicts the file (a redefined schema or channel, a channel
/// without its schema, a message without its channel).
fn take(scan: &mut FileScan, rec: Record<'_>) -> Result<(), Damage> {
    match rec {
        Record::Schema { header, data } => {
            let s = SchemaRecord {
                id: header.id,
                name: header.name,
                encoding: header.encoding,
                data: data.into_owned(),
            };
            match scan.schemas.get(&s.id) {
                Some(old) if *old != s => Err(Damage::Redefined {
                    what: "schema",
                    id: s.id,
                }),
                Some(_) => Ok(()),
                None => {
                    scan.schemas.insert(s.id, s);
                    Ok(())
                }
            }
        }
        Record::Channel(c) => {
            if c.schema_id != 0 && !scan.schemas.contains_key(&c.schema_id) {
                return Err(Damage::MissingSchema {
                    topic: c.topic,
                    schema_id: c.schema_id,
                });
            }
            match scan.channels.get(&c.id) {
                Some(old) if *old != c => Err(Damage::Redefined {
                    what: "channel",
                    id: c.id,
                }),
                Some(_) => Ok(()),
                None => {
                    scan.channels.insert(c.id, c);
                    Ok(())
                }
            }
        }
        Record::Message { header, data } => {
            if !scan.channels.contains_key(&header.channel_id) {
                return Err(Damage::UnknownChannel(header.channel_id));
            }
            scan.messages.push((header, data.into_owned()));
            Ok(())
        }
        Record::Metadata(m) => {
            scan.metadata.push(m);
            Ok(())
        }
        _ => Ok(()),
    }
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, RecordError> {
    std::fs::read(path).map_err(|source| RecordError::Io {
        path: path.to_owned(),
        source,
    })
}

/// [`scan_bytes`] on a file.
pub fn scan_file(path: &Path, read_past_bad_chunks: bool) -> Result<FileScan, RecordError> {
    let buf = read_bytes(path)?;
    scan_bytes(&buf, read_past_bad_chunks).map_err(|reason| RecordError::Corrupt {
        path: path.to_owned(),
        reason,
    })
}

/// The messages and the [`FileInfo`] of a scanned file called `name`.
pub fn scan_contents(name: &str, scan: &FileScan) -> (FileInfo, Vec<RecordedMessage>) {
    let mut info = FileInfo {
        path: name.to_owned(),
        start_ns: u64::MAX,
        end_ns: 0,
        topics: BTreeMap::new(),
        truncated: scan.state != FileState::Complete,
        state: scan.state,
    };
    let mut out = Vec::with_capacity(scan.messages.len());
    for (h, data) in &scan.messages {
        let Some(c) = scan.channels.get(&h.channel_id) else {
            continue; // take() admits no such message
        };
        let type_name = scan
            .schemas
            .get(&c.schema_id)
            .map(|s| s.name.clone())
            .unwrap_or_default();
        let qos = c
            .metadata
            .get("offered_qos_profiles")
            .cloned()
            .unwrap_or_default();
        let e = info
            .topics
            .entry(c.topic.clone())
            .or_insert_with(|| (type_name.clone(), qos, 0));
        e.2 += 1;
        info.start_ns = info.start_ns.min(h.log_time);
        info.end_ns = info.end_ns.max(h.log_time);
        out.push(RecordedMessage {
            topic: c.topic.clone(),
            type_name,
            log_time_ns: h.log_time,
            publish_time_ns: h.publish_time,
            data: data.clone(),
        });
    }
    if info.start_ns == u64::MAX {
        info.start_ns = 0;
    }
    (info, out)
}

/// Reads one MCAP file, tolerating a missing end and stopping at a bad chunk: returns the
/// messages of every complete, valid record before it, and how the file ended.
pub fn read_file(path: &Path) -> Result<(FileInfo, Vec<RecordedMessage>), RecordError> {
    let scan = scan_file(path, false)?;
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or_default()
        .to_owned();
    Ok(scan_contents(&name, &scan))
}

/// The `.mcap` files of a bag directory, in the order they were written (`NAME.mcap.orig`
/// backups and temporary files are not bag files).
pub fn bag_files(dir: &Path) -> Result<Vec<PathBuf>, RecordError> {
    let rd = std::fs::read_dir(dir).map_err(|source| RecordError::Dir {
        path: dir.to_owned(),
        source,
    })?;
    let mut files: Vec<(usize, String, PathBuf)> = rd
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().and_then(|x| x.to_str()) == Some("mcap"))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| !n.starts_with('.'))
        })
        .map(|p| {
            let stem = p
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or_default()
                .to_owned();
            let index = stem
                .rsplit('_')
                .next()
                .and_then(|i| i.parse::<usize>().ok())
                .unwrap_or(usize::MAX);
            (index, stem, p)
        })
        .collect();
    files.sort();
    Ok(files.into_iter().map(|(_, _, p)| p).collect())
}

/// Everything in a bag directory, file by file in name order.
#[derive(Debug, Clone, Default)]
pub struct BagContents {
    pub files: Vec<FileInfo>,
    pub messages: Vec<RecordedMessage>,
    /// Where each file's messages start in `messages` (one entry per file).
    pub file_starts: Vec<usize>,
}

/// Reads every file of a bag directory (each up to its first cut-off or bad record).
pub fn read_bag(dir: &Path) -> Result<BagContents, RecordError> {
    let mut out = BagContents::default();
    for f in bag_files(dir)? {
        let (info, msgs) = read_file(&f)?;
        match info.state {
            FileState::Complete => {}
            FileState::CutOff => log::warn!(
                "{}: cut off (no footer); read its {} complete messages",
                f.display(),
                msgs.len()
            ),
            FileState::BadChunk { offset } => log::warn!(
                "{}: bad chunk at byte {offset}; read the {} messages before it",
                f.display(),
                msgs.len()
            ),
        }
        out.files.push(info);
        out.file_starts.push(out.messages.len());
        out.messages.extend(msgs);
    }
    Ok(out)
}

/// The queries recorded in a bag (in recording order), skipping messages that do not decode.
/// Returns the bag's contents too, for a writer that carries on. [`resume`] also drops
/// duplicates and says what it found.
pub fn read_queries(dir: &Path) -> Result<(Vec<QueriedSample>, BagContents), RecordError> {
    let bag = read_bag(dir)?;
    let mut qs = Vec::new();
    for m in &bag.messages {
        if !m.is::<QueriedSample>(QUERIES_TOPIC) {
            continue;
        }
        match m.decode::<QueriedSample>() {
            Ok(q) => qs.push(q),
            Err(e) => log::warn!("skipping an undecodable query on {}: {e}", m.topic),
        }
    }
    Ok((qs, bag))
}

/// What [`resume`] found in one file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileReport {
    pub name: String,
    pub state: FileState,
    /// Queries of this file in [`Resume::queries`] (after dropping duplicates).
    pub queries_kept: usize,
}

/// A bag read back to carry on recording into it.
#[derive(Debug, Clone)]
pub struct Resume {
    /// The training set D: unique (episode, step), the first recording kept, in bag order.
    pub queries: Vec<QueriedSample>,
    /// For the writer that carries on ([`super::BagWriter::create`]).
    pub files: Vec<FileInfo>,
    /// The highest episode seen, over END events and queries.
    pub last_episode: Option<u32>,
    pub report: Vec<FileReport>,
}

/// Reads a bag to carry on: every file is read up to its end, its cut-off point, or its first
/// bad chunk (CRCs are checked); queries are deduplicated by (episode, step).
pub fn resume(dir: &Path) -> Result<Resume, RecordError> {
    let bag = read_bag(dir)?;
    let mut seen = BTreeSet::new();
    let mut out = Resume {
        queries: Vec::new(),
        files: Vec::new(),
        last_episode: None,
        report: Vec::new(),
    };
    let bump = |last: &mut Option<u32>, e: u32| *last = Some(last.map_or(e, |l| l.max(e)));
    for (i, info) in bag.files.iter().enumerate() {
        let end = bag
            .file_starts
            .get(i + 1)
            .copied()
            .unwrap_or(bag.messages.len());
        let mut kept = 0usize;
        for m in &bag.messages[bag.file_starts[i]..end] {
            if m.is::<QueriedSample>(QUERIES_TOPIC) {
                match m.decode::<QueriedSample>() {
                    Ok(q) => {
                        bump(&mut out.last_episode, q.episode);
                        if seen.insert((q.episode, q.step)) {
                            kept += 1;
                            out.queries.push(q);
                        }
                    }
                    Err(e) => log::warn!("skipping an undecodable query on {}: {e}", m.topic),
                }
            } else if m.is::<EpisodeEvent>(EPISODE_TOPIC) {
                match m.decode::<EpisodeEvent>() {
                    Ok(ev) if ev.kind == EpisodeEvent::END => {
                        bump(&mut out.last_episode, ev.episode)
                    }
                    Ok(_) => {}
                    Err(e) => log::warn!("skipping an undecodable episode event: {e}"),
                }
            }
        }
        out.report.push(FileReport {
            name: info.path.clone(),
            state: info.state,
            queries_kept: kept,
        });
    }
    out.files = bag.files;
    Ok(out)
}

impl fmt::Display for Resume {
    /// `5 files (5 cut off, 1 with a bad chunk at byte 1234 of x_3.mcap): 403 queries kept`
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = self.report.len();
        write!(f, "{n} file{}", if n == 1 { "" } else { "s" })?;
        let not_ended = self
            .report
            .iter()
            .filter(|r| r.state != FileState::Complete)
            .count();
        let bad: Vec<(u64, &str)> = self
            .report
            .iter()
            .filter_map(|r| match r.state {
                FileState::BadChunk { offset } => Some((offset, r.name.as_str())),
                _ => None,
            })
            .collect();
        if not_ended == 0 {
            if n > 0 {
                write!(f, ", all complete")?;
            }
        } else {
            write!(f, " ({not_ended} cut off")?;
            match bad.as_slice() {
                [] => {}
                [(offset, name)] => write!(f, ", 1 with a bad chunk at byte {offset} of {name}")?,
                [(offset, name), ..] => write!(
                    f,
                    ", {} with a bad chunk, the first at byte {offset} of {name}",
                    bad.len()
                )?,
            }
            write!(f, ")")?;
        }
        write!(f, ": {} queries kept", self.queries.len())
    }
}

#[cfg(test)]
mod tests {
    use super::super::{BagWriter, TopicQos};
    use super::*;
    use crate::msgs::{Decision, Header, Time};

    const QOS: TopicQos = TopicQos {
        reliable: true,
        transient_local: false,
        depth: 10,
    };

    fn sample(i: u32) -> QueriedSample {
        QueriedSample {
            header: Header {
                stamp: Time {
                    sec: 10,
                    nanosec: i,
                },
                frame_id: String::new(),
            },
            episode: i / 10,
            step: i % 10,
            model_version: 1,
            observation: vec![i as f64, 0.5],
            expert_action: vec![-(i as f64)],
            novice_action: vec![],
            mu: f64::NAN,
            sigma: 0.0,
        }
    }

    #[test]
    fn write_close_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let bag = dir.path().join("run");
        let mut w = BagWriter::create(&bag, vec![]).unwrap();
        for i in 0..25 {
            w.write(
                "/queries",
                &QOS,
                &sample(i),
                1000 + i as u64,
                1000 + i as u64,
            )
            .unwrap();
            w.write("/decision", &QOS, &Decision::default(), 1000 + i as u64, 0)
                .unwrap();
            w.sync().unwrap();
        }
        w.close().unwrap();
        assert!(bag.join("metadata.yaml").exists());
        let (qs, contents) = read_queries(&bag).unwrap();
        assert_eq!(qs.len(), 25);
        assert_eq!(qs[7].observation, vec![7.0, 0.5]);
        assert!(qs[7].mu.is_nan());
        assert_eq!(contents.files.len(), 1);
        assert!(!contents.files[0].truncated);
        assert_eq!(contents.files[0].topics["/decision"].2, 25);
        // The summary is complete: the strict reader agrees.
        let buf = std::fs::read(bag.join("run_0.mcap")).unwrap();
        let summary = mcap::Summary::read(&buf).unwrap().unwrap();
        assert_eq!(summary.stats.unwrap().message_count, 50);
        assert_eq!(summary.channels.len(), 2);
        let meta_yaml = std::fs::read_to_string(bag.join("metadata.yaml")).unwrap();
        assert!(
            meta_yaml.contains("storage_identifier: mcap"),
            "{meta_yaml}"
        );
    }

    #[test]
    fn a_cut_off_file_yields_its_synced_messages() {
        let dir = tempfile::tempdir().unwrap();
        let bag = dir.path().join("crash");
        let mut w = BagWriter::create(&bag, vec![]).unwrap();
        for i in 0..10 {
            w.write("/queries", &QOS, &sample(i), i as u64, 0).unwrap();
            w.sync().unwrap();
        }
        let path = w.path().to_owned();
        // A crash: nothing more reaches the disk; simulate with a copy of the synced bytes,
        // plus half of a further record.
        let synced = std::fs::read(&path).unwrap();
        std::mem::forget(w);
        let mut cut = synced.clone();
        cut.extend_from_slice(&[0x06, 0x40, 0x00, 0x00]); // a chunk opcode and part of a length
        std::fs::write(&path, &cut).unwrap();
        let (qs, contents) = read_queries(&bag).unwrap();
        assert_eq!(qs.len(), 10);
        assert!(contents.files[0].truncated);
        // Cut at every byte boundary inside the last record: never an error, never a lost
        // earlier record.
        for cut_len in (synced.len() - 60)..synced.len() {
            std::fs::write(&path, &synced[..cut_len]).unwrap();
            let (qs, _) = read_queries(&bag).unwrap();
            assert!(
                qs.len() == 9 || qs.len() == 10,
                "cut at {cut_len}: {}",
                qs.len()
            );
        }
        // A resumed writer starts the next file and lists both in metadata.yaml.
        std::fs::write(&path, &synced).unwrap();
        let (_, contents) = read_queries(&bag).unwrap();
        let mut w2 = BagWriter::create(&bag, contents.files).unwrap();
        assert!(w2.path().ends_with("crash_1.mcap"));
        w2.write("/queries", &QOS, &sample(99), 99, 0).unwrap();
        w2.close().unwrap();
        let (qs, contents) = read_queries(&bag).unwrap();
        assert_eq!(qs.len(), 11);
        assert_eq!(qs[10].step, 9);
        let meta_yaml = std::fs::read_to_string(bag.join("metadata.yaml")).unwrap();
        assert!(meta_yaml.contains("crash_0.mcap") && meta_yaml.contains("crash_1.mcap"));
        assert_eq!(contents.files.len(), 2);
    }

    #[test]
    fn schema_has_dependencies_appended() {
        let s = super::super::schema_text::<QueriedSample>();
        let sep = format!("\n{}\nMSG: std_msgs/Header\n", "=".repeat(80));
        assert!(s.starts_with(QueriedSample::DEFINITION));
        assert!(s.contains(&sep));
        assert!(s.contains("\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"));
    }
}
