//! Optional per-step timestamps of the arbiter's DDS side, for the latency bench
//! (benches/latency/trace_match.py): off unless `BAGGER_STEP_TRACE=PATH` is set when the
//! arbiter starts. Then each input sample delivered to the node (observation, novice and
//! expert command) is kept with its writer's source timestamp, the time RustDDS's event loop
//! received it and the time the arbiter's task took it, and each command with the time it was
//! handed to DDS; at shutdown the rows are written to PATH as CSV
//! (`kind,episode,step,source_ns,received_ns,taken_ns`, nanoseconds since the Unix epoch,
//! 0 where unknown). In memory until then (at most [`MAX_ROWS`], 48 bytes each); when off,
//! each hook is one check of a `OnceLock`.

use std::io::Write;
use std::sync::{Mutex, OnceLock};

use super::pinning::Held;

/// The environment variable naming the CSV file.
pub const ENV: &str = "BAGGER_STEP_TRACE";
/// The most rows kept (about 100 s at 1 kHz with four rows a step); later ones are dropped.
pub const MAX_ROWS: usize = 400_000;

struct Row {
    kind: &'static str,
    episode: u32,
    step: u32,
    source_ns: i64,
    received_ns: i64,
    taken_ns: i64,
}

struct Trace {
    path: String,
    rows: Mutex<Vec<Row>>,
}

fn trace() -> Option<&'static Trace> {
    static T: OnceLock<Option<Trace>> = OnceLock::new();
    T.get_or_init(|| {
        std::env::var(ENV)
            .ok()
            .filter(|p| !p.is_empty())
            .map(|path| Trace {
                path,
                rows: Mutex::new(Vec::with_capacity(1 << 16)),
            })
    })
    .as_ref()
}

fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

fn push(row: Row) {
    if let Some(t) = trace() {
        if let Ok(mut rows) = t.rows.lock() {
            if rows.len() < MAX_ROWS {
                rows.push(row);
            }
        }
    }
}

/// An input sample as the arbiter's task takes it.
pub fn input(h: &Held, info: &ros2_client::MessageInfo) {
    if trace().is_none() {
        return;
    }
    let (kind, episode, step) = match h {
        Held::Observation(o) => ("observation", o.episode, o.step),
        Held::Novice(c) => ("novice", c.episode, c.step),
        Held::Expert(c) => ("expert", c.episode, c.step),
        Held::Episode(_) => return,
    };
    push(Row {
        kind,
        episode,
        step,
        source_ns: info.source_timestamp().map_or(0, |t| t.to_nanos()),
        received_ns: info.received_timestamp().map_or(0, |t| t.to_nanos()),
        taken_ns: now_ns(),
    });
}

/// The command of `episode`, `step` just handed to DDS (its publish returned).
pub fn command(episode: u32, step: u32) {
    if trace().is_none() {
        return;
    }
    push(Row {
        kind: "command",
        episode,
        step,
        source_ns: 0,
        received_ns: 0,
        taken_ns: now_ns(),
    });
}

/// Writes the rows to the file (at shutdown); a failure is logged, not returned: the trace is
/// a diagnostic.
pub fn dump() {
    let Some(t) = trace() else { return };
    let rows = match t.rows.lock() {
        Ok(mut r) => std::mem::take(&mut *r),
        Err(_) => return,
    };
    let write = || -> std::io::Result<()> {
        let mut f = std::io::BufWriter::new(std::fs::File::create(&t.path)?);
        writeln!(f, "kind,episode,step,source_ns,received_ns,taken_ns")?;
        for r in &rows {
            writeln!(
                f,
                "{},{},{},{},{},{}",
                r.kind, r.episode, r.step, r.source_ns, r.received_ns, r.taken_ns
            )?;
        }
        f.flush()
    };
    match write() {
        Ok(()) => log::info!("step trace: {} rows written to {}", rows.len(), t.path),
        Err(e) => log::warn!("step trace: writing {}: {e}", t.path),
    }
}
