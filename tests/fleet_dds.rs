//! The fleet through real DDS (tests/python/test_fleet_dds.py): two arbiters with
//! learner:=fleet and one `bagger learner`, driven by two scripted rclpy sims, finish two
//! lockstep rounds and both gate with the learner's model. Runs inside an isolated network
//! namespace against the `bagger` binary cargo just built (as tests/ros_e2e.rs).
//!
//! Needs the project's venv with rclpy and bagger_msgs; without it the test fails unless
//! `BAGGER_SKIP_ROS_E2E=1` is set (then it says SKIPPED).

use std::path::Path;
use std::process::Command;

#[test]
fn two_arbiters_and_a_learner_through_dds() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = root.join(".venv/bin/python");
    let home = std::env::var("HOME").unwrap_or_else(|_| "/tmp".into());
    let has_msgs = python.exists()
        && Command::new(&python)
            .args(["-c", "import rclpy, bagger_msgs.msg"])
            .env("HOME", &home)
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
    if !has_msgs {
        let msg = "no .venv with rclpy + bagger_msgs (run launch_scripts/setup.sh)";
        if std::env::var("BAGGER_SKIP_ROS_E2E").as_deref() == Ok("1") {
            eprintln!("SKIPPED: {msg}");
            return;
        }
        panic!("{msg}; set BAGGER_SKIP_ROS_E2E=1 to skip");
    }
    let status = Command::new(root.join("tests/python/run_isolated.sh"))
        .arg(&python)
        .args(["-m", "pytest", "-x", "-q", "-p", "no:cacheprovider"])
        .arg(root.join("tests/python/test_fleet_dds.py"))
        .env("BAGGER_BIN", env!("CARGO_BIN_EXE_bagger"))
        .env("PYTHONPATH", root.join("sim_bridge"))
        .env("HOME", &home)
        .current_dir(root)
        .status()
        .expect("running pytest in a network namespace");
    assert!(status.success(), "tests/python/test_fleet_dds.py failed");
}
