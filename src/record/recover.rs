//! `bagger recover`: rewrites the cut-off and damaged files of a bag as complete MCAP files
//! (like `mcap recover` and `ros2 bag reindex`).
//!
//! Each such file is rewritten with every complete, CRC-valid message it holds (chunks with a
//! bad CRC are skipped, the chunks after them kept when the file's framing is sound), the same
//! schemas and channels (ids, metadata), its data-section metadata records, a new `rosbag2`
//! metadata record, and the summary (statistics, chunk and message indexes), footer and end
//! magic that a seeking reader needs. The new file is written beside the old one, fsynced, and
//! renamed over it; the old bytes stay as `NAME.mcap.orig` unless told otherwise. Then
//! `metadata.yaml` is rewritten from what the files hold. A second run changes nothing.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use mcap::WriteOptions;

use super::reader::{bag_files, read_bag, scan_bytes, scan_contents, FileScan, FileState};
use super::writer::{finish_rosbag2, sync_dir, write_bag_metadata};
use super::RecordError;

/// What recovery did to one file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileRecovery {
    pub name: String,
    /// How the file read before.
    pub before: FileState,
    /// Messages in the file now.
    pub messages: usize,
    /// Chunks skipped for a bad CRC (their offsets in the old file).
    pub bad_chunks: Vec<u64>,
    /// The file was rewritten (it was not complete).
    pub rewritten: bool,
    /// Where the old bytes were kept.
    pub backup: Option<PathBuf>,
}

/// What [`recover_bag`] did.
#[derive(Debug)]
pub struct Recovery {
    /// One entry per `.mcap` file, in bag order.
    pub files: Vec<(String, Result<FileRecovery, RecordError>)>,
    /// `metadata.yaml` was rewritten (it did not match the files).
    pub metadata_rewritten: bool,
    /// Every file reads as complete now.
    pub all_readable: bool,
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> RecordError + '_ {
    move |source| RecordError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Writes `scan` as a complete MCAP file to `out`, fsynced.
fn write_complete(out: &Path, name: &str, scan: &FileScan) -> Result<(), RecordError> {
    let io = io_err(out);
    let file = OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .open(out)
        .map_err(&io)?;
    let sync = file.try_clone().map_err(&io)?;
    let mut w = WriteOptions::new()
        .profile("ros2")
        .library(concat!("bagger recover ", env!("CARGO_PKG_VERSION")))
        .compression(None)
        .create(BufWriter::new(file))?;
    for s in scan.schemas.values() {
        w.add_schema_with_id(s.id, &s.name, &s.encoding, &s.data)?;
    }
    for c in scan.channels.values() {
        w.add_channel_with_id(
            c.id,
            c.schema_id,
            &c.topic,
            &c.message_encoding,
            &c.metadata,
        )?;
    }
    for (h, data) in &scan.messages {
        w.write_to_known_channel(h, data)?;
    }
    for m in scan.metadata.iter().filter(|m| m.name != "rosbag2") {
        w.write_metadata(m)?;
    }
    let (info, _) = scan_contents(name, scan);
    finish_rosbag2(&mut w, &info)?;
    let mut inner = w.into_inner();
    inner.flush().map_err(&io)?;
    drop(inner);
    sync.sync_all().map_err(&io)?;
    Ok(())
}

/// A name for the backup of `path` that is not taken: `NAME.mcap.orig`, else `.orig.1`, ...
fn backup_path(path: &Path) -> PathBuf {
    let base = path.as_os_str().to_owned();
    let mut candidate = PathBuf::from({
        let mut b = base.clone();
        b.push(".orig");
        b
    });
    let mut i = 1;
    while candidate.exists() {
        let mut b = base.clone();
        b.push(format!(".orig.{i}"));
        candidate = PathBuf::from(b);
        i += 1;
    }
    candidate
}

/// Recovers one file of a bag (see the module docs); a complete file is left as it is.
pub fn recover_file(path: &Path, backup: bool) -> Result<FileRecovery, RecordError> {
    let buf = std::fs::read(path).map_err(io_err(path))?;
    let scan = scan_bytes(&buf, true).map_err(|reason| RecordError::Corrupt {
        path: path.to_owned(),
        reason,
    })?;
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or_default()
        .to_owned();
    let mut rec = FileRecovery {
        name: name.clone(),
        before: scan.state,
        messages: scan.messages.len(),
        bad_chunks: scan.bad_chunks.clone(),
        rewritten: false,
        backup: None,
    };
    if scan.state == FileState::Complete {
        return Ok(rec);
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    let tmp = dir.join(format!(".{name}.recover.tmp"));
    let written = write_complete(&tmp, &name, &scan).and_then(|_| {
        // Check what was written before it replaces anything.
        let again = std::fs::read(&tmp).map_err(io_err(&tmp))?;
        let check = scan_bytes(&again, false).map_err(|reason| RecordError::Corrupt {
            path: tmp.clone(),
            reason,
        })?;
        if check.state != FileState::Complete || check.messages != scan.messages {
            return Err(RecordError::Corrupt {
                path: tmp.clone(),
                reason: format!(
                    "the rewritten file reads as {:?} with {} of {} messages",
                    check.state,
                    check.messages.len(),
                    scan.messages.len()
                ),
            });
        }
        Ok(())
    });
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    if backup {
        let b = backup_path(path);
        if std::fs::hard_link(path, &b).is_err() {
            std::fs::copy(path, &b).map_err(io_err(&b))?;
            File::open(&b)
                .and_then(|f| f.sync_all())
                .map_err(io_err(&b))?;
        }
        rec.backup = Some(b);
    }
    std::fs::rename(&tmp, path).map_err(io_err(path))?;
    sync_dir(dir);
    rec.rewritten = true;
    Ok(rec)
}

/// Recovers every file of the bag in `dir`, then rewrites `metadata.yaml` from the files.
/// `Err` only when the directory cannot be listed or `metadata.yaml` cannot be written; each
/// file's own outcome is in [`Recovery::files`].
pub fn recover_bag(dir: &Path, backup: bool) -> Result<Recovery, RecordError> {
    let mut files = Vec::new();
    for f in bag_files(dir)? {
        let name = f
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_owned();
        files.push((name, recover_file(&f, backup)));
    }
    let bag = read_bag(dir)?;
    let metadata_rewritten = write_bag_metadata(dir, &bag.files)?;
    let all_readable = files.iter().all(|(_, r)| r.is_ok())
        && bag.files.iter().all(|f| f.state == FileState::Complete);
    Ok(Recovery {
        files,
        metadata_rewritten,
        all_readable,
    })
}
