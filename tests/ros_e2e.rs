//! The rclpy <-> Rust end-to-end tests (tests/python/test_ros_e2e.py), run inside an isolated
//! network namespace against the `bagger` binary cargo just built.
//!
//! They need the project's venv with rclpy and bagger_msgs built for it
//! (launch_scripts/setup.sh). Without it the test says so and passes only when
//! `BAGGER_SKIP_ROS_E2E=1` is set; otherwise it fails, so a missing setup is never mistaken for
//! a pass.

use std::path::Path;
use std::process::Command;

#[test]
fn rclpy_end_to_end() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = root.join(".venv/bin/python");
    let has_msgs = python.exists()
        && Command::new(&python)
            .args(["-c", "import rclpy, bagger_msgs.msg, mcap_ros2, rosbags"])
            .env(
                "HOME",
                std::env::var("HOME").unwrap_or_else(|_| "/tmp".into()),
            )
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
    if !has_msgs {
        let msg = "no .venv with rclpy + bagger_msgs + mcap-ros2-support + rosbags (run launch_scripts/setup.sh)";
        if std::env::var("BAGGER_SKIP_ROS_E2E").as_deref() == Ok("1") {
            eprintln!("SKIPPED: {msg}");
            return;
        }
        panic!("{msg}; set BAGGER_SKIP_ROS_E2E=1 to skip");
    }
    let status = Command::new(root.join("tests/python/run_isolated.sh"))
        .arg(&python)
        .args(["-m", "pytest", "-x", "-q", "-p", "no:cacheprovider"])
        .arg(root.join("tests/python/test_ros_e2e.py"))
        .env("BAGGER_BIN", env!("CARGO_BIN_EXE_bagger"))
        .env(
            "HOME",
            std::env::var("HOME").unwrap_or_else(|_| "/tmp".into()),
        )
        .current_dir(root)
        .status()
        .expect("running pytest in a network namespace");
    assert!(status.success(), "tests/python/test_ros_e2e.py failed");
}
