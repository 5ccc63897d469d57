//! The rclpy <-> Rust end-to-end tests (tests/python/test_ros_e2e.py), run inside an isolated
//! network namespace against the `bagger` binary cargo just built.
//!
//! They need the project's venv with rclpy and bagger_msgs built for it
//! (launch_scripts/setup.sh). Without it the test says so and passes only when
//! `BAGGER_SKIP_ROS_E2E=1` is set; otherwise it fails, so a missing setup is never mistaken for
//! a pass.

mod common;

#[test]
fn rclpy_end_to_end() {
    common::run_python_test(
        "test_ros_e2e.py",
        "rclpy, bagger_msgs.msg, mcap_ros2, rosbags",
        env!("CARGO_BIN_EXE_bagger"),
    );
}
