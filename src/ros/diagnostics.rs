//! The arbiter's `/diagnostics` (diagnostic_msgs/DiagnosticArray), once a second.
//!
//! Two statuses, named after the node: `<fqn>: arbitration` (the source in control, counts of
//! steps, queries, fallbacks and rejected inputs, input ages, model version) and
//! `<fqn>: recording` (OK while recording, ERROR when the recording directory cannot be written;
//! arbitration goes on regardless).

use std::time::Duration;

use super::step_timing::StepTimes;
use crate::arbiter::Counters;
use crate::msgs::{DiagnosticArray, DiagnosticStatus, Header, KeyValue, Source};

/// The recorder's state. `lost` counts the labels (queries) it could not record, over its
/// life; they were neither acknowledged nor added to D.
#[derive(Debug, Clone, PartialEq)]
pub enum RecordingState {
    /// No recording directory configured.
    Off,
    /// Recording to `path` (the file being written); `queries` recorded and fsynced so far.
    Ok {
        path: String,
        queries: u64,
        lost: u64,
    },
    /// Not recording since `error` (the latest attempt's); retrying once a second.
    Failed {
        path: String,
        error: String,
        lost: u64,
    },
}

/// What the diagnostics report, gathered by the node.
#[derive(Debug, Clone)]
pub struct Snapshot<'a> {
    pub node_fqn: &'a str,
    pub counters: &'a Counters,
    /// Counters at the previous report (to tell recent fallbacks from old ones).
    pub previous: &'a Counters,
    pub last_source: Option<Source>,
    pub model_version: u64,
    pub dataset_size: usize,
    pub retraining: bool,
    pub gate: &'a str,
    pub tau: f64,
    pub k: f64,
    /// `fixed` or `calibrated`.
    pub k_mode: &'a str,
    /// Where the `k` in use came from: `parameter`, or the calibration (target, residuals).
    pub k_source: &'a str,
    pub observation_age: Option<Duration>,
    pub novice_age: Option<Duration>,
    pub expert_age: Option<Duration>,
    pub malformed_messages: u64,
    pub recording: &'a RecordingState,
    /// Labels the gate wanted that could not be recorded (so are not queries), and that count
    /// at the previous report.
    pub labels_unrecorded: u64,
    pub previous_labels_unrecorded: u64,
    pub last_latency: Option<Duration>,
    pub max_latency: Option<Duration>,
    /// The arbiter's own time per step since the start (observation received -> command
    /// handed to DDS): `step_time_{p50,p99,p999,max}_us` and `step_time_count`.
    pub step_times: Option<StepTimes>,
    /// The arbiter's work per step: from the event that completed it (its last input, or its
    /// deadline) to the command handed to DDS: `step_work_{p50,p99,p999,max}_us`.
    pub step_work: Option<StepTimes>,
}

fn kv(key: &str, value: impl ToString) -> KeyValue {
    KeyValue {
        key: key.to_owned(),
        value: value.to_string(),
    }
}

fn micros(d: Option<Duration>) -> String {
    d.map_or_else(
        || "never".to_owned(),
        |d| format!("{:.1}", d.as_secs_f64() * 1e6),
    )
}

fn age(d: Option<Duration>) -> String {
    d.map_or_else(
        || "never".to_owned(),
        |d| format!("{:.1}", d.as_secs_f64() * 1e3),
    )
}

/// Builds the DiagnosticArray for one report.
pub fn build(s: &Snapshot<'_>) -> DiagnosticArray {
    let c = s.counters;
    let recent_fallbacks = c.fallback.saturating_sub(s.previous.fallback);
    let recent_rejected: u64 = c.rejected.values().sum::<u64>()
        - s.previous
            .rejected
            .values()
            .sum::<u64>()
            .min(c.rejected.values().sum::<u64>());
    let recent_refused = c
        .refused_observations
        .saturating_sub(s.previous.refused_observations);
    let recent_skipped = c.skipped_steps.saturating_sub(s.previous.skipped_steps);
    let recent_steps = c.steps.saturating_sub(s.previous.steps);
    let recent_unrecorded = s
        .labels_unrecorded
        .saturating_sub(s.previous_labels_unrecorded);
    let (level, message) = if recent_unrecorded > 0 {
        (
            DiagnosticStatus::ERROR,
            format!(
                "{recent_unrecorded} expert labels could not be recorded in the last report period (not queries, not in D)"
            ),
        )
    } else if recent_refused > 0 && recent_refused >= recent_steps {
        (
            DiagnosticStatus::ERROR,
            format!(
                "{recent_refused} observations refused and {recent_steps} steps decided in the last report period"
            ),
        )
    } else if recent_refused > 0 || recent_skipped > 0 {
        (
            DiagnosticStatus::WARN,
            format!(
                "{recent_refused} observations refused, {recent_skipped} steps never observed in the last report period"
            ),
        )
    } else if recent_fallbacks > 0 {
        (
            DiagnosticStatus::WARN,
            format!("{recent_fallbacks} fallback commands in the last report period"),
        )
    } else if recent_rejected > 0 {
        (
            DiagnosticStatus::WARN,
            format!("{recent_rejected} inputs rejected in the last report period"),
        )
    } else {
        (
            DiagnosticStatus::OK,
            match s.last_source {
                Some(src) => format!("{} in control", src.as_str()),
                None => "waiting for observations".to_owned(),
            },
        )
    };
    let mut values = vec![
        kv(
            "source_in_control",
            s.last_source.map_or("NONE", Source::as_str),
        ),
        kv("steps", c.steps),
        kv("novice_steps", c.novice),
        kv("expert_steps", c.expert),
        kv("fallback_steps", c.fallback),
        kv("queries", c.queries),
        kv("model_version", s.model_version),
        kv("dataset_size", s.dataset_size),
        kv("retraining", s.retraining),
        kv("gate", s.gate),
        kv("tau", s.tau),
        kv("k", s.k),
        kv("k_mode", s.k_mode),
        kv("k_source", s.k_source),
        kv("observation_age_ms", age(s.observation_age)),
        kv("novice_command_age_ms", age(s.novice_age)),
        kv("expert_command_age_ms", age(s.expert_age)),
        kv("duplicate_observations", c.duplicate_observations),
        kv("out_of_order_observations", c.out_of_order_observations),
        kv("refused_observations", c.refused_observations),
        kv("skipped_steps", c.skipped_steps),
        kv("labels_unrecorded", s.labels_unrecorded),
        kv("stale_commands", c.stale_commands),
        kv("duplicate_commands", c.duplicate_commands),
        kv("early_commands_dropped", c.early_commands_dropped),
        kv("idle_steps", c.idle_steps),
        kv("labels_deferred", c.labels_deferred),
        kv("deferrals_ignored", c.deferrals_ignored),
        kv("malformed_messages", s.malformed_messages),
        kv("last_latency_ms", age(s.last_latency)),
        kv("max_latency_ms", age(s.max_latency)),
        kv("step_time_count", s.step_times.map_or(0, |t| t.count)),
        kv("step_time_p50_us", micros(s.step_times.map(|t| t.p50))),
        kv("step_time_p99_us", micros(s.step_times.map(|t| t.p99))),
        kv("step_time_p999_us", micros(s.step_times.map(|t| t.p999))),
        kv("step_time_max_us", micros(s.step_times.map(|t| t.max))),
        kv("step_work_p50_us", micros(s.step_work.map(|t| t.p50))),
        kv("step_work_p99_us", micros(s.step_work.map(|t| t.p99))),
        kv("step_work_p999_us", micros(s.step_work.map(|t| t.p999))),
        kv("step_work_max_us", micros(s.step_work.map(|t| t.max))),
    ];
    for (k, v) in &c.rejected {
        values.push(kv(&format!("rejected.{k}"), v));
    }
    for (k, v) in &c.reasons {
        values.push(kv(&format!("reason.{k}"), v));
    }
    let arbitration = DiagnosticStatus {
        level,
        name: format!("{}: arbitration", s.node_fqn),
        message,
        hardware_id: s.node_fqn.to_owned(),
        values,
    };
    let recording = match s.recording {
        RecordingState::Off => DiagnosticStatus {
            level: DiagnosticStatus::OK,
            name: format!("{}: recording", s.node_fqn),
            message: "off (no recording directory)".into(),
            hardware_id: s.node_fqn.to_owned(),
            values: vec![kv("state", "off")],
        },
        RecordingState::Ok {
            path,
            queries,
            lost,
        } => DiagnosticStatus {
            // Recording, but labels were lost earlier: a WARN until the node restarts.
            level: if *lost > 0 {
                DiagnosticStatus::WARN
            } else {
                DiagnosticStatus::OK
            },
            name: format!("{}: recording", s.node_fqn),
            message: if *lost > 0 {
                format!("recording to {path} ({lost} labels lost earlier)")
            } else {
                format!("recording to {path}")
            },
            hardware_id: s.node_fqn.to_owned(),
            values: vec![
                kv("state", "ok"),
                kv("path", path),
                kv("queries_recorded", queries),
                kv("labels_lost", lost),
            ],
        },
        RecordingState::Failed { path, error, lost } => DiagnosticStatus {
            level: DiagnosticStatus::ERROR,
            name: format!("{}: recording", s.node_fqn),
            message: format!("NOT recording ({lost} labels lost, retrying): {error}"),
            hardware_id: s.node_fqn.to_owned(),
            values: vec![
                kv("state", "error"),
                kv("path", path),
                kv("error", error),
                kv("labels_lost", lost),
            ],
        },
    };
    DiagnosticArray {
        header: Header::now(""),
        status: vec![arbitration, recording],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn snap<'a>(c: &'a Counters, p: &'a Counters, r: &'a RecordingState) -> Snapshot<'a> {
        Snapshot {
            node_fqn: "/bagger_arbiter",
            counters: c,
            previous: p,
            last_source: Some(Source::Expert),
            model_version: 2,
            dataset_size: 10,
            retraining: false,
            gate: "bagger",
            tau: 0.15,
            k: 2.0,
            k_mode: "fixed",
            k_source: "parameter",
            observation_age: Some(Duration::from_millis(3)),
            novice_age: None,
            expert_age: None,
            malformed_messages: 0,
            recording: r,
            labels_unrecorded: 0,
            previous_labels_unrecorded: 0,
            last_latency: None,
            max_latency: None,
            step_times: None,
            step_work: None,
        }
    }

    #[test]
    fn levels() {
        let prev = Counters::default();
        let mut c = Counters {
            steps: 5,
            expert: 5,
            ..Default::default()
        };
        let a = build(&snap(&c, &prev, &RecordingState::Off));
        assert_eq!(a.status[0].level, DiagnosticStatus::OK);
        assert_eq!(a.status[1].level, DiagnosticStatus::OK);
        c.fallback = 1;
        let failed = RecordingState::Failed {
            path: "/x".into(),
            error: "denied".into(),
            lost: 3,
        };
        let a = build(&snap(&c, &prev, &failed));
        assert_eq!(a.status[0].level, DiagnosticStatus::WARN);
        assert_eq!(a.status[1].level, DiagnosticStatus::ERROR);
        assert!(a.status[1]
            .values
            .iter()
            .any(|kv| kv.key == "labels_lost" && kv.value == "3"));
        let back = RecordingState::Ok {
            path: "/x/b_1.mcap".into(),
            queries: 9,
            lost: 3,
        };
        assert_eq!(
            build(&snap(&c, &prev, &back)).status[1].level,
            DiagnosticStatus::WARN
        );
        assert!(a.status[0]
            .values
            .iter()
            .any(|kv| kv.key == "fallback_steps" && kv.value == "1"));
        // The same fallback one report later is no longer news.
        let a = build(&snap(&c, &c.clone(), &RecordingState::Off));
        assert_eq!(a.status[0].level, DiagnosticStatus::OK);
    }

    #[test]
    fn refused_observations_and_lost_labels_are_not_ok() {
        let prev = Counters {
            steps: 5,
            ..Default::default()
        };
        let mut c = Counters {
            steps: 10,
            refused_observations: 1,
            ..Default::default()
        };
        // One refused among five decided: WARN.
        let a = build(&snap(&c, &prev, &RecordingState::Off));
        assert_eq!(
            a.status[0].level,
            DiagnosticStatus::WARN,
            "{:?}",
            a.status[0]
        );
        // Five refused and none decided (every step got nothing): ERROR.
        c.steps = 5;
        c.refused_observations = 5;
        let a = build(&snap(&c, &prev, &RecordingState::Off));
        assert_eq!(
            a.status[0].level,
            DiagnosticStatus::ERROR,
            "{:?}",
            a.status[0]
        );
        // Gaps in the step numbers: WARN.
        let c = Counters {
            steps: 10,
            skipped_steps: 3,
            ..Default::default()
        };
        let a = build(&snap(&c, &prev, &RecordingState::Off));
        assert_eq!(a.status[0].level, DiagnosticStatus::WARN);
        // A label that could not be recorded: ERROR, once.
        let c = Counters {
            steps: 10,
            ..Default::default()
        };
        let mut s = snap(&c, &prev, &RecordingState::Off);
        s.labels_unrecorded = 2;
        assert_eq!(build(&s).status[0].level, DiagnosticStatus::ERROR);
        s.previous_labels_unrecorded = 2;
        assert_eq!(build(&s).status[0].level, DiagnosticStatus::OK);
    }

    #[test]
    fn step_times_are_reported_in_microseconds() {
        let c = Counters::default();
        let value = |a: &DiagnosticArray, key: &str| {
            a.status[0]
                .values
                .iter()
                .find(|kv| kv.key == key)
                .map(|kv| kv.value.clone())
                .unwrap()
        };
        let a = build(&snap(&c, &c, &RecordingState::Off));
        assert_eq!(value(&a, "step_time_p99_us"), "never");
        assert_eq!(value(&a, "step_time_count"), "0");
        let mut h = crate::ros::step_timing::StepTiming::new();
        for us in [10, 12, 11, 500] {
            h.record(Duration::from_micros(us));
        }
        let mut s = snap(&c, &c, &RecordingState::Off);
        s.step_times = h.summary();
        let a = build(&s);
        assert_eq!(value(&a, "step_time_count"), "4");
        assert_eq!(value(&a, "step_time_max_us"), "500.0");
        assert_eq!(value(&a, "step_time_p999_us"), "500.0");
        assert_eq!(value(&a, "step_work_p50_us"), "never");
        let p50: f64 = value(&a, "step_time_p50_us").parse().unwrap();
        assert!((11.0..=11.7).contains(&p50), "{p50}");
    }
}
