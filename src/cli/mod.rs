//! The subcommands of the `bagger` binary, one module each.
pub mod arbiter;
pub mod novice;
pub mod recover;
pub mod replay;
pub mod train;

use anyhow::Context;

/// Runs a ROS 2 node's future to completion: checks that ROS arguments start with
/// `--ros-args`, sets `ROS_DISTRO` (ros2-client checks it against the distribution it speaks,
/// Jazzy) before any thread exists, and drives `node` on a two-thread tokio runtime.
pub fn run_node<F, E>(what: &'static str, ros_args: &[String], node: F) -> anyhow::Result<()>
where
    F: std::future::Future<Output = Result<(), E>>,
    E: std::error::Error + Send + Sync + 'static,
{
    if let Some(first) = ros_args.first() {
        anyhow::ensure!(
            first == "--ros-args",
            "unexpected argument {first:?} (ROS arguments go after --ros-args)"
        );
    }
    if std::env::var_os("ROS_DISTRO").is_none() {
        std::env::set_var("ROS_DISTRO", "jazzy");
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    rt.block_on(node).context(what)?;
    // DDS threads may linger; the node is done.
    rt.shutdown_timeout(std::time::Duration::from_millis(500));
    Ok(())
}
