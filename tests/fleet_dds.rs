//! The fleet through real DDS (tests/python/test_fleet_dds.py): two arbiters with
//! learner:=fleet and one `bagger learner`, driven by two scripted rclpy sims, finish two
//! lockstep rounds and both gate with the learner's model. Runs inside an isolated network
//! namespace against the `bagger` binary cargo just built (as tests/ros_e2e.rs).
//!
//! Needs the project's venv with rclpy and bagger_msgs; without it the test fails unless
//! `BAGGER_SKIP_ROS_E2E=1` is set (then it says SKIPPED).

mod common;

#[test]
fn two_arbiters_and_a_learner_through_dds() {
    common::run_python_test(
        "test_fleet_dds.py",
        "rclpy, bagger_msgs.msg",
        env!("CARGO_BIN_EXE_bagger"),
    );
}
