//! Recording under faults, on real files: a bag cut off at every byte (kill -9 at any moment),
//! a flipped byte in a chunk, a real SIGKILL of a process recording queries, and a read-only
//! and a full disk (a private mount namespace with a 200 kB tmpfs). After each: what
//! `resume` reads, and what `recover` makes of it (checked with mcap's seeking reader).

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command as Process, Stdio};
use std::time::{Duration, Instant};

use bagger::msgs::{EpisodeEvent, Header, Observation, QueriedSample, Time};
use bagger::record::{bag_files, recover_bag, resume, scan_bytes, BagWriter, FileState, TopicQos};
use bagger::ros::recorder::{Recorder, RecorderTopics};

const QOS: TopicQos = TopicQos {
    reliable: true,
    transient_local: false,
    depth: 10,
};

fn sample(episode: u32, step: u32) -> QueriedSample {
    QueriedSample {
        header: Header {
            stamp: Time {
                sec: 100 + episode as i32,
                nanosec: step,
            },
            frame_id: String::new(),
        },
        episode,
        step,
        model_version: 1,
        observation: vec![episode as f64, step as f64, 0.25],
        expert_action: vec![-(step as f64)],
        novice_action: vec![0.5],
        mu: 0.1,
        sigma: 0.2,
    }
}

fn topics() -> RecorderTopics {
    RecorderTopics::in_namespace("/")
}

/// Top-level records of an MCAP file: (offset, opcode, end).
fn records(buf: &[u8]) -> Vec<(usize, u8, usize)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= buf.len() {
        let len = u64::from_le_bytes(buf[pos + 1..pos + 9].try_into().unwrap()) as usize;
        let end = pos + 9 + len;
        out.push((pos, buf[pos], end));
        if buf[pos] == 0x0f || buf[pos] == 0x02 {
            break; // data end, footer
        }
        pos = end;
    }
    out
}

/// A closed bag of `n` queries, each synced (so each in its own chunk).
fn write_bag(dir: &Path, n: u32) -> PathBuf {
    let mut w = BagWriter::create(dir, vec![]).unwrap();
    for i in 0..n {
        w.write("/queries", &QOS, &sample(0, i), 1000 + i as u64, 0)
            .unwrap();
        w.sync().unwrap();
    }
    let p = w.path().to_owned();
    w.close().unwrap();
    p
}

/// Opens `path` the way a seeking reader does (summary, chunk indexes) and returns each
/// message's (log time, data), plus the strict streaming reader's count.
fn seek_read(path: &Path) -> Vec<(u64, Vec<u8>)> {
    let buf = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&buf)
        .unwrap_or_else(|e| panic!("{}: summary: {e}", path.display()))
        .expect("a summary");
    let mut out = Vec::new();
    for idx in &summary.chunk_indexes {
        for m in summary.stream_chunk(&buf, idx).unwrap() {
            let m = m.unwrap();
            out.push((m.log_time, m.data.into_owned()));
        }
    }
    assert_eq!(
        summary.stats.as_ref().map(|s| s.message_count),
        Some(out.len() as u64),
        "statistics"
    );
    let strict = mcap::MessageStream::new(&buf)
        .unwrap()
        .collect::<Result<Vec<_>, _>>()
        .unwrap();
    assert_eq!(strict.len(), out.len());
    out
}

#[test]
fn a_bag_cut_at_every_byte_keeps_exactly_its_complete_records_and_recovers() {
    let tmp = tempfile::tempdir().unwrap();
    let full_path = write_bag(&tmp.path().join("full"), 12);
    let full = std::fs::read(&full_path).unwrap();
    let recs = records(&full);
    let chunk_ends: Vec<usize> = recs.iter().filter(|r| r.1 == 0x06).map(|r| r.2).collect();
    assert_eq!(chunk_ends.len(), 12, "one chunk per synced query");
    let originals = seek_read(&full_path);
    for cut in 0..full.len() {
        let scan = scan_bytes(&full[..cut], false).unwrap();
        let expect = chunk_ends.iter().filter(|&&e| e <= cut).count();
        assert_eq!(scan.messages.len(), expect, "cut at {cut}");
        assert_eq!(scan.state, FileState::CutOff, "cut at {cut}");
    }
    assert_eq!(scan_bytes(&full, false).unwrap().state, FileState::Complete);
    // Recovery at record boundaries and inside records: the seeking reader opens the result
    // and finds the same messages as the original's first ones.
    let mut cuts: Vec<usize> = recs.iter().map(|r| r.0).collect();
    cuts.extend(recs.iter().map(|r| (r.0 + r.2) / 2));
    cuts.extend([0, 5, 8, full.len() - 1]);
    for (i, cut) in cuts.into_iter().enumerate() {
        let dir = tmp.path().join(format!("cut{i}"));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(format!("cut{i}_0.mcap"));
        std::fs::write(&path, &full[..cut]).unwrap();
        let before = resume(&dir).unwrap();
        let r = recover_bag(&dir, true).unwrap();
        assert!(r.all_readable, "cut at {cut}: {r:?}");
        let got = seek_read(&path);
        let expect = chunk_ends.iter().filter(|&&e| e <= cut).count();
        assert_eq!(got.len(), expect, "cut at {cut}");
        assert_eq!(got[..], originals[..expect], "cut at {cut}");
        assert_eq!(resume(&dir).unwrap().queries, before.queries);
        // The old bytes are kept, and not read as part of the bag.
        let orig = dir.join(format!("cut{i}_0.mcap.orig"));
        assert_eq!(std::fs::read(&orig).unwrap(), &full[..cut]);
        assert_eq!(bag_files(&dir).unwrap(), vec![path.clone()]);
        // Idempotent: a second run changes nothing.
        let bytes = std::fs::read(&path).unwrap();
        let meta = std::fs::read(dir.join("metadata.yaml")).unwrap();
        let again = recover_bag(&dir, true).unwrap();
        assert!(!again.metadata_rewritten);
        assert!(again
            .files
            .iter()
            .all(|(_, f)| !f.as_ref().unwrap().rewritten));
        assert_eq!(std::fs::read(&path).unwrap(), bytes);
        assert_eq!(std::fs::read(dir.join("metadata.yaml")).unwrap(), meta);
        assert!(!dir.join(format!("cut{i}_0.mcap.orig.1")).exists());
    }
}

#[test]
fn a_flipped_byte_in_a_chunk_is_found_by_resume_and_skipped_by_recover() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("flip");
    let path = write_bag(&dir, 10);
    let second = BagWriter::create(&dir, resume(&dir).unwrap().files).unwrap();
    drop(second); // an empty, complete second file
    let mut buf = std::fs::read(&path).unwrap();
    let chunks: Vec<(usize, u8, usize)> =
        records(&buf).into_iter().filter(|r| r.1 == 0x06).collect();
    let (start, _, end) = chunks[4];
    buf[end - 20] ^= 0x10; // inside the message data of the 5th chunk
    std::fs::write(&path, &buf).unwrap();
    let r = resume(&dir).unwrap();
    assert_eq!(r.queries.len(), 4, "reading stops at the bad chunk");
    assert_eq!(
        r.report[0].state,
        FileState::BadChunk {
            offset: start as u64
        }
    );
    assert_eq!(r.report[0].queries_kept, 4);
    assert_eq!(r.report[1].state, FileState::Complete);
    let line = r.to_string();
    assert_eq!(
        line,
        format!("2 files (1 cut off, 1 with a bad chunk at byte {start} of flip_0.mcap): 4 queries kept"),
    );
    let rec = recover_bag(&dir, false).unwrap();
    assert!(rec.all_readable);
    let f0 = rec.files[0].1.as_ref().unwrap();
    assert_eq!(f0.bad_chunks, vec![start as u64]);
    assert_eq!(f0.messages, 9);
    assert!(!rec.files[1].1.as_ref().unwrap().rewritten);
    assert!(!dir.join("flip_0.mcap.orig").exists(), "--no-backup");
    let got = seek_read(&path);
    assert_eq!(got.len(), 9);
    let after = resume(&dir).unwrap();
    let steps: Vec<u32> = after.queries.iter().map(|q| q.step).collect();
    assert_eq!(steps, vec![0, 1, 2, 3, 5, 6, 7, 8, 9]);
    assert_eq!(after.to_string(), "2 files, all complete: 9 queries kept");
    let meta = std::fs::read_to_string(dir.join("metadata.yaml")).unwrap();
    assert!(
        meta.contains("flip_0.mcap") && meta.contains("flip_1.mcap"),
        "{meta}"
    );
    assert!(meta.contains("message_count: 9"), "{meta}");
}

/// The child of [`kill_9_while_recording`]: records queries (with inputs in between) until
/// it is killed, printing each acknowledged one.
#[test]
#[ignore = "run by kill_9_while_recording"]
fn child_records_until_killed() {
    let Some(dir) = std::env::var_os("BAGGER_FAULT_KILL_DIR") else {
        panic!("BAGGER_FAULT_KILL_DIR is not set: this is kill_9_while_recording's child");
    };
    let mut rec = Recorder::new(topics(), true, true);
    rec.open(Path::new(&dir), vec![]);
    let mut out = std::io::stdout().lock();
    for i in 0u32.. {
        let (e, s) = (i / 50, i % 50);
        rec.observation(&Observation {
            header: Header::now(""),
            episode: e,
            step: s,
            data: vec![0.5; 64],
        });
        if s == 0 {
            assert!(rec.episode(&EpisodeEvent {
                kind: EpisodeEvent::START,
                episode: e,
                ..Default::default()
            }));
        }
        if rec.query(&sample(e, s)) {
            use std::io::Write;
            writeln!(out, "acked {e} {s}").unwrap();
            out.flush().unwrap();
        }
    }
}

#[test]
fn kill_9_while_recording() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("killed");
    let exe = std::env::current_exe().unwrap();
    let mut child = Process::new(&exe)
        .args([
            "--exact",
            "child_records_until_killed",
            "--ignored",
            "--nocapture",
        ])
        .env("BAGGER_FAULT_KILL_DIR", &dir)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut acked = BTreeSet::new();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    while acked.len() < 300 {
        let line = lines.next().expect("the child stopped early").unwrap();
        if let Some(rest) = line.strip_prefix("acked ") {
            let mut it = rest.split(' ').map(|x| x.parse::<u32>().unwrap());
            acked.insert((it.next().unwrap(), it.next().unwrap()));
        }
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    // What was printed before the kill (the pipe may hold a few more acks).
    for line in lines.map_while(Result::ok) {
        if let Some(rest) = line.strip_prefix("acked ") {
            let mut it = rest.split(' ').map(|x| x.parse::<u32>().unwrap());
            acked.insert((it.next().unwrap(), it.next().unwrap()));
        }
    }
    let r = resume(&dir).unwrap();
    assert_eq!(r.report.len(), 1);
    assert_eq!(r.report[0].state, FileState::CutOff);
    let on_disk: BTreeSet<(u32, u32)> = r.queries.iter().map(|q| (q.episode, q.step)).collect();
    let missing: Vec<_> = acked.difference(&on_disk).collect();
    assert!(missing.is_empty(), "acknowledged, not on disk: {missing:?}");
    // At most the one query in flight when the kill came is on disk unacknowledged.
    assert!(
        on_disk.len() <= acked.len() + 1,
        "{} vs {}",
        on_disk.len(),
        acked.len()
    );
    assert_eq!(r.last_episode, on_disk.iter().map(|q| q.0).max());
    let rec = recover_bag(&dir, true).unwrap();
    assert!(rec.all_readable, "{rec:?}");
    let path = bag_files(&dir).unwrap().remove(0);
    let got = seek_read(&path);
    let after = resume(&dir).unwrap();
    assert_eq!(after.queries, r.queries);
    assert!(got.len() >= r.queries.len());
    assert_eq!(after.report[0].state, FileState::Complete);
}

#[derive(Default)]
struct Tally {
    acked: BTreeSet<(u32, u32)>,
    refused: u64,
    step: u32,
}

impl Tally {
    fn query(&mut self, rec: &mut Recorder, episode: u32) -> bool {
        let ok = rec.query(&sample(episode, self.step));
        if ok {
            self.acked.insert((episode, self.step));
        } else {
            self.refused += 1;
        }
        self.step += 1;
        ok
    }
}

fn sh(cmd: &str) {
    let st = Process::new("sh").args(["-c", cmd]).status().unwrap();
    assert!(st.success(), "{cmd}: {st}");
}

/// Inside a private mount namespace (see [`read_only_and_full_disk`]): a recorder on a 200 kB
/// tmpfs that is read-only at first, then writable, then full, then freed.
#[test]
#[ignore = "run by read_only_and_full_disk, inside unshare -m"]
fn child_read_only_and_full_disk() {
    let Some(mnt) = std::env::var_os("BAGGER_FAULT_MOUNT") else {
        panic!("BAGGER_FAULT_MOUNT is not set: this is read_only_and_full_disk's child");
    };
    let mnt = PathBuf::from(mnt);
    let m = mnt.display();
    sh(&format!("mount -t tmpfs -o size=200k bagger_fault {m}"));
    let dir = mnt.join("bag");
    std::fs::create_dir_all(&dir).unwrap();
    sh(&format!("mount -o remount,ro {m}"));

    let mut rec = Recorder::new(topics(), false, false);
    rec.open(&dir, vec![]);
    let mut t = Tally::default();
    // Read-only: nothing is acknowledged.
    for _ in 0..20 {
        assert!(!t.query(&mut rec, 0));
    }
    assert!(matches!(
        rec.state,
        bagger::ros::diagnostics::RecordingState::Failed { lost: 20, .. }
    ));
    // Writable again: the next query after a second opens a file and is acknowledged.
    sh(&format!("mount -o remount,rw {m}"));
    std::thread::sleep(Duration::from_millis(1100));
    for _ in 0..20 {
        assert!(t.query(&mut rec, 1));
    }
    let first_file = rec.path().unwrap().to_owned();
    // Full: fill the disk, keep querying.
    let filler = mnt.join("filler");
    {
        use std::io::Write;
        let mut f = std::fs::File::create(&filler).unwrap();
        while f.write_all(&[7u8; 4096]).is_ok() {}
        let _ = f.sync_all();
    }
    let refused_before = t.refused;
    for _ in 0..60 {
        t.query(&mut rec, 2);
    }
    assert!(t.refused - refused_before >= 50, "the disk is full");
    // Space back: a new file.
    std::fs::remove_file(&filler).unwrap();
    let start = Instant::now();
    let mut back = 0;
    while start.elapsed() < Duration::from_secs(3) && back < 20 {
        if t.query(&mut rec, 3) {
            back += 1;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(back, 20, "recording came back");
    let second_file = rec.path().unwrap().to_owned();
    assert_ne!(first_file, second_file);
    assert!(rec.episode(&EpisodeEvent {
        kind: EpisodeEvent::END,
        episode: 3,
        ..Default::default()
    }));
    assert_eq!(rec.lost(), t.refused);
    rec.close();

    let r = resume(&dir).unwrap();
    let on_disk: BTreeSet<(u32, u32)> = r.queries.iter().map(|q| (q.episode, q.step)).collect();
    assert_eq!(
        on_disk, t.acked,
        "the bag holds exactly the acknowledged queries"
    );
    assert_eq!(r.queries.len(), t.acked.len());
    assert_eq!(r.last_episode, Some(3));
    let files = bag_files(&dir).unwrap();
    assert!(files.len() >= 2, "{files:?}");
    let meta = std::fs::read_to_string(dir.join("metadata.yaml")).unwrap();
    for f in &files {
        let name = f.file_name().unwrap().to_str().unwrap();
        assert!(meta.contains(name), "{name} not in metadata.yaml:\n{meta}");
    }
    let rec = recover_bag(&dir, true).unwrap();
    assert!(rec.all_readable, "{rec:?}");
    assert_eq!(resume(&dir).unwrap().queries, r.queries);
    println!(
        "fault child: {} acked, {} refused, {} files: {r}",
        t.acked.len(),
        t.refused,
        files.len()
    );
}

#[test]
fn read_only_and_full_disk() {
    let tmp = tempfile::tempdir().unwrap();
    let exe = std::env::current_exe().unwrap();
    let out = Process::new("unshare")
        .arg("-m")
        .arg(&exe)
        .args([
            "--exact",
            "child_read_only_and_full_disk",
            "--ignored",
            "--nocapture",
        ])
        .env("BAGGER_FAULT_MOUNT", tmp.path())
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "this test needs `unshare -m` (util-linux) and root to mount a small tmpfs in a \
                 private mount namespace: {e}"
            )
        });
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "the read-only / full-disk child failed (it needs `unshare -m` and root to mount a \
         tmpfs):\n{text}"
    );
    assert!(text.contains("fault child:"), "{text}");
    println!("{text}");
}
