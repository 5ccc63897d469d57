//! What the tests' ArbiterNode handed out: one `Outputs` that keeps every output, shared by
//! the DDS-free node tests (each test file uses the fields it checks), and the synthetic
//! settings, states and events they feed it.
#![allow(dead_code)]

use std::path::Path;

use bagger::msgs::{
    ArbiterStatus, Command, Decision, DiagnosticArray, EpisodeEvent, ExpertRequest, FleetProgress,
    FleetQuery, Handover, Header, Observation, PolicyUpdate,
};
use bagger::record::Resume;
use bagger::ros::arbiter_node::{ArbiterNode, NodeInit, Outputs, TrainJob};
use bagger::ros::arbiter_params::{param_specs, Settings};
use bagger::ros::args::ParamSource;
use bagger::ros::params::ParamSet;
use bagger::ros::recorder::RecorderTopics;

/// The state size of the synthetic observations ([`state`]).
pub const OBS: usize = 10;

/// What the node handed out, in order.
#[derive(Default)]
pub struct Captured {
    pub commands: Vec<Command>,
    pub decisions: Vec<Decision>,
    pub statuses: Vec<ArbiterStatus>,
    pub policies: Vec<PolicyUpdate>,
    pub diagnostics: Vec<DiagnosticArray>,
    pub jobs: Vec<TrainJob>,
    pub requests: Vec<ExpertRequest>,
    pub handovers: Vec<Handover>,
    pub fleet_queries: Vec<FleetQuery>,
    pub fleet_progress: Vec<FleetProgress>,
    /// Command and decision (episode, step, kind) in the order they were handed out.
    pub order: Vec<(u32, u32, &'static str)>,
}

impl Outputs for Captured {
    fn command(&mut self, c: Command) {
        self.order.push((c.episode, c.step, "command"));
        self.commands.push(c);
    }
    fn decision(&mut self, d: Decision) {
        self.order.push((d.episode, d.step, "decision"));
        self.decisions.push(d);
    }
    fn status(&mut self, s: ArbiterStatus) {
        self.statuses.push(s);
    }
    fn policy(&mut self, p: PolicyUpdate) {
        self.policies.push(p);
    }
    fn diagnostics(&mut self, d: DiagnosticArray) {
        self.diagnostics.push(d);
    }
    fn train(&mut self, job: TrainJob) {
        self.jobs.push(job);
    }
    fn expert_request(&mut self, r: ExpertRequest) {
        self.requests.push(r);
    }
    fn handover(&mut self, h: Handover) {
        self.handovers.push(h);
    }
    fn fleet_query(&mut self, q: FleetQuery) {
        self.fleet_queries.push(q);
    }
    fn fleet_progress(&mut self, p: FleetProgress) {
        self.fleet_progress.push(p);
    }
}

/// `-p name:=value` overrides, as the command line gives them.
pub fn overrides(pairs: &[(&str, &str)]) -> Vec<ParamSource> {
    pairs
        .iter()
        .map(|(n, v)| ParamSource::Override {
            name: (*n).into(),
            value: (*v).into(),
        })
        .collect()
}

pub fn settings(pairs: &[(&str, &str)]) -> Settings {
    let p = ParamSet::load(&param_specs(), &overrides(pairs), "/bagger_arbiter").unwrap();
    Settings::from_params(&p).unwrap()
}

pub fn topics() -> RecorderTopics {
    RecorderTopics::in_namespace("/")
}

pub fn node(s: Settings, record_dir: Option<&Path>, resume: Option<Resume>) -> ArbiterNode {
    ArbiterNode::new(NodeInit {
        settings: s,
        fqn: "/bagger_arbiter".into(),
        topics: topics(),
        record_dir: record_dir.map(Path::to_path_buf),
        resume,
        model: None,
    })
    .unwrap()
}

pub fn state(e: u32, k: u32) -> Vec<f64> {
    (0..OBS)
        .map(|i| ((f64::from(e) * 31.0 + f64::from(k) * 7.0 + i as f64) * 0.37).sin())
        .collect()
}

pub fn expert_action(s: &[f64]) -> Vec<f64> {
    vec![
        (0.8 * s[0]).clamp(-1.0, 1.0),
        (-0.5 * s[1]).clamp(-1.0, 1.0),
    ]
}

pub fn obs(e: u32, k: u32) -> Observation {
    Observation {
        header: Header::now("sim"),
        episode: e,
        step: k,
        data: state(e, k),
    }
}

pub fn event(kind: u8, e: u32, length: u32) -> EpisodeEvent {
    EpisodeEvent {
        header: Header::now("sim"),
        kind,
        episode: e,
        episode_return: -1.0,
        length,
    }
}

/// Runs `tests/python/<file>` with pytest inside an isolated network namespace
/// (tests/python/run_isolated.sh) against the `bagger` binary cargo just built, and asserts
/// that it passed. `imports` are the Python modules it needs: without the project's venv
/// holding them the test fails, unless `BAGGER_SKIP_ROS_E2E=1` (then it says SKIPPED), so a
/// missing setup is never mistaken for a pass.
pub fn run_python_test(file: &str, imports: &str, bagger_bin: &str) {
    use std::process::Command as Process;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = root.join(".venv/bin/python");
    let home = std::env::var("HOME").unwrap_or_else(|_| "/tmp".into());
    let has_msgs = python.exists()
        && Process::new(&python)
            .args(["-c", &format!("import {imports}")])
            .env("HOME", &home)
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
    if !has_msgs {
        let msg = format!("no .venv with {imports} (run launch_scripts/setup.sh)");
        if std::env::var("BAGGER_SKIP_ROS_E2E").as_deref() == Ok("1") {
            eprintln!("SKIPPED: {msg}");
            return;
        }
        panic!("{msg}; set BAGGER_SKIP_ROS_E2E=1 to skip");
    }
    let status = Process::new(root.join("tests/python/run_isolated.sh"))
        .arg(&python)
        .args(["-m", "pytest", "-x", "-q", "-p", "no:cacheprovider"])
        .arg(root.join("tests/python").join(file))
        .env("BAGGER_BIN", bagger_bin)
        .env("PYTHONPATH", root.join("sim_bridge"))
        .env("HOME", &home)
        .current_dir(root)
        .status()
        .expect("running pytest in a network namespace");
    assert!(status.success(), "tests/python/{file} failed");
}
