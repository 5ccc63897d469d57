//! Every declared parameter of the arbiter and the novice against hostile values (NaN, +-Inf,
//! 1e300, -1, 0, strings, arrays of the wrong length, empty arrays, mappings): from `-p` and
//! from a params file, through `ParamSet::load` and `Settings::from_params`, in several
//! contexts (defaults, each shipped config, other gates, predictors and fallbacks). No value may
//! panic; a refused one gives one line naming the parameter; an accepted one is inside the
//! spec's range. Then the real binary on a few of them (exit 2, one stderr line, before DDS),
//! and every parameter through `check_runtime`.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use bagger::ros::arbiter_params::{check_runtime, load_settings, load_sources, param_specs};
use bagger::ros::args::ParamSource;
use bagger::ros::novice_node;
use bagger::ros::params::{ParamSet, ParamSpec};
use ros2_client::ParameterValue as P;

/// The values every parameter is tried with, as written after `-p name:=`.
const VALUES: &[&str] = &[
    ".nan",
    "nan",
    "NaN",
    ".inf",
    "-.inf",
    "inf",
    "-inf",
    "1e300",
    "-1e300",
    "1e308",
    "-1",
    "-1.0",
    "0",
    "0.0",
    "1",
    "99999999999999999999",
    "hello",
    "''",
    "true",
    "[]",
    "[1.0]",
    "[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]",
    "[0, 0]",
    "[.nan, 1.0]",
    "[-1e300, 1e300]",
    "[a, b]",
    "[1, a]",
    "{a: 1}",
];

/// Values no parameter may take, whatever its range: non-finite or absurd numbers.
const NEVER: &[&str] = &[
    ".nan",
    ".inf",
    "-.inf",
    "1e300",
    "-1e300",
    "1e308",
    "[.nan, 1.0]",
    "[-1e300, 1e300]",
];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn config(task: &str) -> ParamSource {
    ParamSource::File(root().join("config").join(format!("{task}.yaml")))
}

fn set(name: &str, value: &str) -> ParamSource {
    ParamSource::Override {
        name: name.into(),
        value: value.into(),
    }
}

/// Settings the other parameters are in while one is fuzzed: every branch of from_params.
fn contexts() -> Vec<(&'static str, Vec<ParamSource>)> {
    vec![
        ("defaults", vec![]),
        ("reacher", vec![config("reacher")]),
        ("hopper", vec![config("hopper")]),
        ("pusher", vec![config("pusher")]),
        (
            "realtime, safe_command",
            vec![
                config("reacher"),
                set("mode", "realtime"),
                set("fallback", "safe_command"),
                set("safe_command", "[0.0, 0.0]"),
            ],
        ),
        (
            "dagger linear",
            vec![set("gate", "dagger"), set("dagger_beta_schedule", "linear")],
        ),
        ("safedagger", vec![set("gate", "safedagger")]),
        (
            "calibrated, ensemble",
            vec![set("k_mode", "calibrated"), set("predictor", "ensemble")],
        ),
    ]
}

/// What is wrong with the outcome of loading `sources` (None: fine): a panic, an error that
/// does not name `name` or spans lines, or an accepted value outside the spec.
fn judge(
    spec: &ParamSpec,
    load: impl FnOnce() -> Result<ParamSet, String>,
    what: &str,
) -> Option<String> {
    match catch_unwind(AssertUnwindSafe(load)) {
        Err(panic) => {
            let msg = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            Some(format!("{what}: PANIC {msg}"))
        }
        Ok(Err(e)) if !e.contains(spec.name) => {
            Some(format!("{what}: error names no {}: {e}", spec.name))
        }
        Ok(Err(e)) if e.contains('\n') => Some(format!("{what}: error spans lines: {e}")),
        Ok(Err(_)) => None,
        Ok(Ok(p)) => match p.get(spec.name) {
            None => Some(format!("{what}: accepted, but {} is gone", spec.name)),
            Some(v) if std::mem::discriminant(v) != std::mem::discriminant(&spec.default) => Some(
                format!("{what}: accepted as {v:?}, not of the declared type"),
            ),
            Some(v) => spec
                .check(v)
                .err()
                .map(|e| format!("{what}: accepted outside its range: {e}")),
        },
    }
}

/// One params file per value, `name: VALUE` in the node's section.
fn params_file(dir: &Path, node: &str, name: &str, value: &str, n: usize) -> PathBuf {
    let path = dir.join(format!("p{n}.yaml"));
    std::fs::write(
        &path,
        format!("/**/{node}:\n  ros__parameters:\n    {name}: {value}\n"),
    )
    .unwrap();
    path
}

#[test]
fn every_arbiter_parameter_against_hostile_values() {
    let dir = tempfile::tempdir().unwrap();
    let mut failures = Vec::new();
    let mut tried = 0usize;
    let mut accepted = 0usize;
    let mut n = 0;
    for spec in param_specs() {
        for value in VALUES {
            n += 1;
            let file = params_file(dir.path(), "bagger_arbiter", spec.name, value, n);
            for (ctx, base) in contexts() {
                for (how, src) in [
                    ("-p", set(spec.name, value)),
                    ("file", ParamSource::File(file.clone())),
                ] {
                    let mut sources = base.clone();
                    sources.push(src);
                    tried += 1;
                    let what = format!("{}:={value} ({how}, {ctx})", spec.name);
                    let mut ok = false;
                    let problem = judge(
                        &spec,
                        || {
                            let (p, _settings) = load_sources(&sources, "/bagger_arbiter")
                                .map_err(|e| e.to_string())?;
                            ok = true;
                            Ok(p)
                        },
                        &what,
                    );
                    accepted += usize::from(ok);
                    failures.extend(problem);
                    if ok && NEVER.contains(value) {
                        failures.push(format!("{what}: accepted"));
                    }
                }
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {tried} loads went wrong:\n{}",
        failures.len(),
        failures.join("\n")
    );
    // The test can fail both ways: some values are good ones ("1", "0.0" for many).
    assert!(
        accepted > 0 && accepted < tried,
        "{accepted} of {tried} accepted"
    );
    eprintln!("{tried} loads, {accepted} accepted, none panicked");
}

#[test]
fn the_issues_values_are_refused_and_good_ones_pass() {
    for (name, value) in [
        ("expert_timeout_ms", "1e300"),
        ("novice_timeout_ms", "1e300"),
        ("startup_wait_ms", "1e300"),
        ("obs_dim", "0"),
        ("tau", "-1"),
        ("tau", "0.0"),
        ("k", "1e308"),
        ("gp_inducing", "0"),
        ("act_dim", "0"),
        ("novelty_std", "-1.0"),
        ("action_low", "[1.0, 1.0]"),
    ] {
        let argv = ["--ros-args", "-p", &format!("{name}:={value}")];
        let err = match load_settings(&argv) {
            Ok(_) => panic!("{name}:={value} accepted"),
            Err(e) => e.to_string(),
        };
        assert!(
            err.starts_with(&format!("parameter {name}")),
            "{name}:={value}: {err}"
        );
    }
    for task in ["reacher", "hopper", "pusher"] {
        let file = root().join("config").join(format!("{task}.yaml"));
        let argv = ["--ros-args", "--params-file", file.to_str().unwrap()];
        let (p, s) = load_settings(&argv).unwrap();
        assert!(p.ignored.is_empty(), "{task}: {:?}", p.ignored);
        assert!(s.arbiter.obs_dim >= 10);
        // Under a namespace too (the files' keys are /**/bagger_arbiter).
        let argv = [&argv[..], &["-r", "__ns:=/robot1"]].concat();
        let (p2, _) = load_settings(&argv).unwrap();
        assert_eq!(p2.get("obs_dim"), p.get("obs_dim"));
    }
}

#[test]
fn every_novice_parameter_against_hostile_values() {
    let dir = tempfile::tempdir().unwrap();
    let specs = novice_node::param_specs();
    let mut failures = Vec::new();
    let mut n = 0;
    for spec in &specs {
        for value in VALUES {
            n += 1;
            let file = params_file(dir.path(), "bagger_novice", spec.name, value, n);
            for src in [set(spec.name, value), ParamSource::File(file)] {
                let what = format!("novice {}:={value} ({src:?})", spec.name);
                let problem = judge(
                    spec,
                    || {
                        let p =
                            ParamSet::load(&specs, std::slice::from_ref(&src), "/bagger_novice")
                                .map_err(|e| e.to_string())?;
                        // What the node reads from them.
                        p.usize("obs_dim").map_err(|e| e.to_string())?;
                        p.string("frame_id").map_err(|e| e.to_string())?;
                        Ok(p)
                    },
                    &what,
                );
                failures.extend(problem);
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn every_parameter_through_check_runtime() {
    let values = [
        P::Double(f64::NAN),
        P::Double(f64::INFINITY),
        P::Double(f64::NEG_INFINITY),
        P::Double(1e300),
        P::Double(-1.0),
        P::Double(0.0),
        P::Double(0.5),
        P::Integer(-1),
        P::Integer(0),
        P::Integer(1),
        P::Integer(i64::MAX),
        P::String("hello".into()),
        P::String(String::new()),
        P::Boolean(true),
        P::DoubleArray(vec![]),
        P::DoubleArray(vec![1.0]),
        P::DoubleArray(vec![f64::NAN; 7]),
        P::IntegerArray(vec![0, 0]),
        P::StringArray(vec!["a".into()]),
        P::NotSet,
    ];
    let mut accepted = Vec::new();
    for spec in param_specs() {
        for v in &values {
            let r = catch_unwind(|| check_runtime(spec.name, v))
                .unwrap_or_else(|_| panic!("check_runtime({}, {v:?}) panicked", spec.name));
            match r {
                Ok(()) => {
                    assert!(spec.runtime, "{} is not a run-time parameter", spec.name);
                    assert!(
                        std::mem::discriminant(v) == std::mem::discriminant(&spec.default)
                            && spec.check(v).is_ok(),
                        "{} = {v:?} accepted at run time",
                        spec.name
                    );
                    accepted.push(format!("{}={v:?}", spec.name));
                }
                Err(e) if !spec.runtime => assert_eq!(
                    e,
                    format!("{} is read-only while running", spec.name),
                    "{v:?}"
                ),
                Err(e) => assert!(e.contains(spec.name), "{}: {e}", spec.name),
            }
        }
    }
    // tau 0.5; k 0.0 and 0.5: nothing else of these is a good run-time value.
    assert_eq!(
        accepted,
        ["tau=Double(0.5)", "k=Double(0.0)", "k=Double(0.5)"]
    );
}

/// Runs the real binary with `-p` arguments inside a fresh network namespace; returns
/// (exit code, stderr, how long it took). Kills it after 20 s (it must end long before).
fn run_arbiter(args: &[&str]) -> (Option<i32>, String, Duration) {
    let start = Instant::now();
    let mut child = Command::new(root().join("launch_scripts/isolated.sh"))
        .arg(env!("CARGO_BIN_EXE_bagger"))
        .arg("arbiter")
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("launch_scripts/isolated.sh runs");
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if start.elapsed() > Duration::from_secs(20) {
            child.kill().unwrap();
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let out = child.wait_with_output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        start.elapsed(),
    )
}

#[test]
fn the_binary_refuses_bad_parameters_with_one_line_before_dds() {
    let dir = tempfile::tempdir().unwrap();
    let bad_file = params_file(dir.path(), "bagger_arbiter", "tau", "-1", 0);
    let bad_file = bad_file.to_str().unwrap();
    for (args, name) in [
        (
            vec!["--ros-args", "-p", "expert_timeout_ms:=1e300"],
            "expert_timeout_ms",
        ),
        (vec!["--ros-args", "-p", "obs_dim:=0"], "obs_dim"),
        (vec!["--ros-args", "-p", "act_dim:=0"], "act_dim"),
        (vec!["--ros-args", "-p", "k:=1e308"], "k"),
        (vec!["--ros-args", "-p", "tau:=.nan"], "tau"),
        (vec!["--ros-args", "-p", "novelty_std:=-1.0"], "novelty_std"),
        (vec!["--ros-args", "-p", "mc_samples:=many"], "mc_samples"),
        (vec!["--ros-args", "-p", "action_low:=[1.0]"], "action_low"),
        (vec!["--ros-args", "--params-file", bad_file], "tau"),
    ] {
        let (code, stderr, took) = run_arbiter(&args);
        assert_eq!(code, Some(2), "{args:?}: stderr {stderr}");
        let lines: Vec<&str> = stderr.lines().collect();
        assert_eq!(lines.len(), 1, "{args:?}: one line, got {stderr:?}");
        assert!(
            lines[0].starts_with(&format!("bagger arbiter: parameter {name}: ")),
            "{args:?}: {stderr}"
        );
        // No DDS participant was made: that alone takes longer than the whole run here.
        assert!(took < Duration::from_secs(5), "{args:?} took {took:?}");
    }
    let (_, stderr, _) = run_arbiter(&["--ros-args", "-p", "expert_timeout_ms:=1e300"]);
    assert_eq!(
        stderr.trim_end(),
        "bagger arbiter: parameter expert_timeout_ms: 1e300 is out of range (0, 3600000] ms (from -p)"
    );
}

#[test]
fn help_lists_every_parameter() {
    let out = Command::new(env!("CARGO_BIN_EXE_bagger"))
        .args(["arbiter", "--help"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let help = String::from_utf8(out.stdout).unwrap();
    for spec in param_specs() {
        let line = format!(
            "  {}: {}, default {}, allowed {}",
            spec.name,
            spec.type_name(),
            spec.default_text(),
            spec.constraint.text()
        );
        assert!(help.contains(&line), "--help lacks {line:?}");
        assert!(
            help.contains(spec.description),
            "--help lacks {}",
            spec.name
        );
    }
}
