//! Reading bags back, including files cut off by a crash.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mcap::MessageStream;

use super::{decode, RecordError, QUERIES_TOPIC};
use crate::msgs::{QueriedSample, RosMessage};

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
            return Err(RecordError::Cdr(format!(
                "{} holds {}, not {}",
                self.topic,
                self.type_name,
                M::type_name()
            )));
        }
        decode(&self.data)
    }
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
    /// The file ended before its footer (a crash): only its complete records were read.
    pub truncated: bool,
}

/// Everything in a bag directory, file by file in name order.
#[derive(Debug, Clone, Default)]
pub struct BagContents {
    pub files: Vec<FileInfo>,
    pub messages: Vec<RecordedMessage>,
}

/// Reads one MCAP file, tolerating a missing end: returns the messages of every complete record
/// and whether the file was cut off.
pub fn read_file(path: &Path) -> Result<(FileInfo, Vec<RecordedMessage>), RecordError> {
    let buf = std::fs::read(path).map_err(|source| RecordError::Io {
        path: path.to_owned(),
        source,
    })?;
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or_default()
        .to_owned();
    let mut info = FileInfo {
        path: name,
        start_ns: u64::MAX,
        end_ns: 0,
        topics: BTreeMap::new(),
        truncated: false,
    };
    let mut out = Vec::new();
    let complete = buf.len() >= 8 && buf.ends_with(mcap::MAGIC);
    let stream = MessageStream::new_with_options(&buf, mcap::read::Options::IgnoreEndMagic.into());
    match stream {
        Ok(stream) => {
            for m in stream {
                match m {
                    Ok(m) => {
                        let type_name = m
                            .channel
                            .schema
                            .as_ref()
                            .map(|s| s.name.clone())
                            .unwrap_or_default();
                        let qos = m
                            .channel
                            .metadata
                            .get("offered_qos_profiles")
                            .cloned()
                            .unwrap_or_default();
                        let e = info
                            .topics
                            .entry(m.channel.topic.clone())
                            .or_insert_with(|| (type_name.clone(), qos, 0));
                        e.2 += 1;
                        info.start_ns = info.start_ns.min(m.log_time);
                        info.end_ns = info.end_ns.max(m.log_time);
                        out.push(RecordedMessage {
                            topic: m.channel.topic.clone(),
                            type_name,
                            log_time_ns: m.log_time,
                            publish_time_ns: m.publish_time,
                            data: m.data.into_owned(),
                        });
                    }
                    Err(e) => {
                        if complete {
                            return Err(e.into());
                        }
                        // A record cut off by the crash: everything before it is good.
                        info.truncated = true;
                        break;
                    }
                }
            }
        }
        Err(e) => {
            if complete {
                return Err(e.into());
            }
            info.truncated = true; // not even a full header: an empty file
        }
    }
    if !complete {
        info.truncated = true;
    }
    if info.start_ns == u64::MAX {
        info.start_ns = 0;
    }
    Ok((info, out))
}

/// The `.mcap` files of a bag directory, in the order they were written.
fn bag_files(dir: &Path) -> Result<Vec<PathBuf>, RecordError> {
    let rd = std::fs::read_dir(dir).map_err(|source| RecordError::Dir {
        path: dir.to_owned(),
        source,
    })?;
    let mut files: Vec<(usize, String, PathBuf)> = rd
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().and_then(|x| x.to_str()) == Some("mcap"))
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

/// Reads every file of a bag directory.
pub fn read_bag(dir: &Path) -> Result<BagContents, RecordError> {
    let mut out = BagContents::default();
    for f in bag_files(dir)? {
        let (info, msgs) = read_file(&f)?;
        if info.truncated {
            log::warn!(
                "{}: cut off (no footer); read its {} complete messages",
                f.display(),
                msgs.len()
            );
        }
        out.files.push(info);
        out.messages.extend(msgs);
    }
    Ok(out)
}

/// The queries recorded in a bag (the training set D, in recording order), skipping messages
/// that do not decode. Returns the bag's contents too, for a writer that carries on.
pub fn read_queries(dir: &Path) -> Result<(Vec<QueriedSample>, BagContents), RecordError> {
    let bag = read_bag(dir)?;
    let mut qs = Vec::new();
    for m in &bag.messages {
        if m.type_name != QueriedSample::type_name() {
            continue;
        }
        if !(m.topic == QUERIES_TOPIC || m.topic.ends_with(&format!("/{QUERIES_TOPIC}"))) {
            continue;
        }
        match m.decode::<QueriedSample>() {
            Ok(q) => qs.push(q),
            Err(e) => log::warn!("skipping an undecodable query on {}: {e}", m.topic),
        }
    }
    Ok((qs, bag))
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
