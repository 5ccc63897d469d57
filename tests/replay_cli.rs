//! `bagger train` and `bagger replay` as a person runs them: files in, files out, one-line
//! errors.

mod replay_support;

use std::path::Path;
use std::process::{Command, Output};

use bagger::core::model::Model;
use bagger::msgs::{Header, QueriedSample, Time};
use bagger::record::{BagWriter, TopicQos};
use replay_support::*;

fn bagger(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bagger"))
        .args(args)
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// An arbiter-style recording: QueriedSample messages only.
fn queries_bag(dir: &Path, n: u32) {
    let mut w = BagWriter::create(dir, Vec::new()).unwrap();
    let qos = TopicQos {
        reliable: true,
        transient_local: false,
        depth: 100,
    };
    for k in 0..n {
        let s = state(0, k);
        let q = QueriedSample {
            header: Header {
                stamp: Time::from_nanos(T0_NS + k as u64),
                frame_id: String::new(),
            },
            episode: k / 50,
            step: k % 50,
            model_version: 1,
            observation: s.clone(),
            expert_action: expert_action(&s),
            novice_action: vec![],
            mu: 0.1,
            sigma: 0.01,
        };
        w.write("/queries", &qos, &q, T0_NS + k as u64, T0_NS + k as u64)
            .unwrap();
    }
    w.close().unwrap();
}

#[test]
fn train_from_queries_then_replay_with_sweep_and_targets() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("run1");
    queries_bag(&rec, 300);
    let model = dir.path().join("m.safetensors");
    let o = bagger(&[
        "train",
        rec.to_str().unwrap(),
        "--out",
        model.to_str().unwrap(),
        "--model-version",
        "4",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        text(&o.stdout).contains("on 300 samples (300 recorded queries)"),
        "{}",
        text(&o.stdout)
    );
    let m = Model::load(&model).unwrap();
    assert_eq!((m.version, m.obs_dim(), m.act_dim()), (4, 11, 2));
    assert!(m.predictor.is_some());

    let bag = dir.path().join("b.mcap");
    std::fs::write(&bag, bagger_bag(2, 200, Some(16384))).unwrap();
    let out = dir.path().join("out");
    let args = [
        "replay",
        bag.to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--sweep",
        "tau=0.02:0.6:12",
        "--target-query-rate",
        "0.4",
        "--target-miss-rate",
        "0.05",
        "--quiet",
    ];
    for _ in 0..2 {
        let o = bagger(&args);
        assert!(o.status.success(), "{}", text(&o.stderr));
        let stdout = text(&o.stdout);
        assert!(stdout.contains("400 steps from 1 bag(s)"), "{stdout}");
        assert!(stdout.contains("calibrated k = "), "{stdout}");
        assert!(stdout.contains("tau for query rate <= 0.4"), "{stdout}");
    }
    // The second run replaced the first's decisions.
    let files: Vec<_> = std::fs::read_dir(out.join("decisions"))
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(files.len(), 2, "{files:?}"); // decisions_0.mcap and metadata.yaml
    let csv = std::fs::read_to_string(out.join("sweep.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2 * 12);
    // The figure is drawn from the CSV by sim_bridge.sweep_plot (tests/python/test_sweep_plot.py).
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["steps"], 400);
    assert_eq!(summary["labelled"], 400);
    assert_eq!(summary["miss_rate_complete"], true);
    assert!(summary["calibration"]["k"].as_f64().unwrap().is_finite());
    assert!(summary["tau_for_target_query_rate"].as_f64().is_some());
    // The decisions read back through the library reader.
    let d = bagger::replay::bag::read_roles(
        &out.join("decisions"),
        &bagger::replay::bag::BagOptions {
            decisions_topic: "/replay/decision".into(),
            ..Default::default()
        },
    );
    // A decisions-only bag has no steps to replay: a clear error, not a panic.
    assert!(d.unwrap_err().to_string().contains("no observation topic"));
}

#[test]
fn on_the_fly_model_and_truncated_bag() {
    let dir = tempfile::tempdir().unwrap();
    let full = bagger_bag(1, 300, Some(4096));
    let bag = dir.path().join("cut.mcap");
    std::fs::write(&bag, &full[..full.len() * 2 / 3]).unwrap();
    let out = dir.path().join("o");
    let o = bagger(&[
        "replay",
        bag.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let err = text(&o.stderr);
    assert!(
        err.contains("warning: ") && err.contains("file is cut off"),
        "{err}"
    );
    assert!(text(&o.stdout).contains("trained") || err.contains("trained"));
    // The model saw most labelled steps: the replay's figure is the held-out one, and the one
    // over every step says it is in-sample.
    let stdout = text(&o.stdout);
    assert!(stdout.contains("held-out miss rate "), "{stdout}");
    assert!(
        stdout.contains("in-sample: the model was trained on "),
        "{stdout}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["miss_rate_in_sample"], true);
    let held = summary["held_out"]["labelled"].as_u64().unwrap();
    let labelled = summary["labelled"].as_u64().unwrap();
    // About the 0.3 held out of the labelled steps, and never all of them.
    assert!(held > 0 && held < labelled, "{held} of {labelled}");
    assert!(
        (held as f64 / labelled as f64 - 0.3).abs() < 0.1,
        "{held} of {labelled}"
    );
}

#[test]
fn bad_inputs_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"hello").unwrap();
    let missing = dir.path().join("missing.mcap");
    let mut corrupt = bagger_bag(1, 300, Some(2048));
    let n = corrupt.len();
    corrupt[n / 3] ^= 0xFF;
    corrupt[n / 3 + 1] ^= 0xFF;
    let corrupt_p = dir.path().join("corrupt.mcap");
    std::fs::write(&corrupt_p, &corrupt).unwrap();
    for (p, what) in [
        (&empty, "empty file"),
        (&junk, "not an MCAP file"),
        (&missing, "cannot read the file"),
        (&corrupt_p, "corrupt"),
    ] {
        for cmd in ["replay", "train"] {
            let o = if cmd == "replay" {
                bagger(&[
                    "replay",
                    p.to_str().unwrap(),
                    "--out",
                    dir.path().join("x").to_str().unwrap(),
                ])
            } else {
                bagger(&[
                    "train",
                    p.to_str().unwrap(),
                    "--out",
                    dir.path().join("m").to_str().unwrap(),
                ])
            };
            assert_eq!(o.status.code(), Some(1), "{cmd} {what}");
            let err = text(&o.stderr);
            let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
            assert_eq!(lines.len(), 1, "{cmd} {what}: {err}");
            assert!(
                lines[0].starts_with(&format!("error: {}", p.display())),
                "{}",
                lines[0]
            );
            assert!(lines[0].contains(what), "{}", lines[0]);
            assert!(!err.contains("panicked"));
        }
    }
}
