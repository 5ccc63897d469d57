//! `bagger recover DIR`: makes every file of a bag readable by the seeking readers (like
//! `mcap recover` and `ros2 bag reindex`).
//!
//! Each file that is cut off (a crash, a full disk) or holds a chunk with a bad CRC is rewritten
//! as a complete MCAP file with every complete, CRC-valid message, its schemas, channels and
//! metadata, the `rosbag2` metadata record, the summary with statistics, footer and end magic;
//! the old bytes stay as `NAME.mcap.orig` unless `--no-backup`. `metadata.yaml` is rewritten
//! from the files. One line per file, then a summary; exit status 0 when every file is readable
//! afterwards. A second run changes nothing.

use std::path::PathBuf;

use anyhow::Context;

use bagger::record::{recover_bag, FileState};

/// Options of `bagger recover`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The bag directory (its `*.mcap` files and `metadata.yaml`).
    pub dir: PathBuf,
    /// Do not keep the old bytes of a rewritten file as `NAME.mcap.orig`.
    #[arg(long)]
    pub no_backup: bool,
}

fn state(s: FileState) -> String {
    match s {
        FileState::Complete => "complete".into(),
        FileState::CutOff => "cut off".into(),
        FileState::BadChunk { offset } => format!("bad chunk at byte {offset}"),
    }
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let r = recover_bag(&a.dir, !a.no_backup)
        .with_context(|| format!("recovering {}", a.dir.display()))?;
    let (mut rewritten, mut failed) = (0usize, 0usize);
    for (name, f) in &r.files {
        match f {
            Ok(f) if f.rewritten => {
                rewritten += 1;
                let skipped = match f.bad_chunks.len() {
                    0 => String::new(),
                    n => format!(", {n} bad chunk(s) skipped"),
                };
                let backup = f
                    .backup
                    .as_ref()
                    .map(|b| format!(", old bytes in {}", b.display()))
                    .unwrap_or_default();
                println!(
                    "{name}: {}: rewritten with {} messages{skipped}{backup}",
                    state(f.before),
                    f.messages
                );
            }
            Ok(f) => println!("{name}: complete, {} messages, unchanged", f.messages),
            Err(e) => {
                failed += 1;
                println!("{name}: NOT recovered: {e}");
            }
        }
    }
    println!(
        "{}: {} files, {rewritten} rewritten, {failed} failed; metadata.yaml {}",
        a.dir.display(),
        r.files.len(),
        if r.metadata_rewritten {
            "rewritten"
        } else {
            "unchanged"
        }
    );
    anyhow::ensure!(
        r.all_readable,
        "{} is not readable as a whole (see above)",
        a.dir.display()
    );
    Ok(())
}
