//! The ROS graph as ros2-client gives it: a subscription to `ros_discovery_info` (each
//! participant's nodes and their readers' and writers' GIDs) and its samples turned into the
//! plain data [`super::pinning::Pinning`] takes.

use ros2_client::entities_info::ParticipantEntitiesInfo;
use ros2_client::{Context, MessageTypeName, Node, Subscription};

use super::pinning::Gid;
use super::{qos, RosError};

/// A reader of `ros_discovery_info` on `node`'s participant: reliable and transient local,
/// so it gets every participant's current entry when it starts.
pub fn discovery_subscription(
    ctx: &Context,
    node: &mut Node,
) -> Result<Subscription<ParticipantEntitiesInfo>, RosError> {
    let q = qos::reliable(100).durability(ros2_client::qos::Durability::TransientLocal);
    let topic = ctx
        .create_topic(
            ros2_client::builtin_topics::ros_discovery::TOPIC_NAME.to_owned(),
            MessageTypeName::new("rmw_dds_common", "ParticipantEntitiesInfo"),
            &q,
        )
        .map_err(RosError::dds)?;
    node.create_subscription(&topic, Some(q))
        .map_err(RosError::dds)
}

#[derive(serde::Deserialize)]
struct NodeWriters {
    node_namespace: String,
    node_name: String,
    writer_gid_seq: Vec<[u8; ros2_client::gid::GID_LENGTH]>,
}

/// One participant's GID and its nodes (fully qualified name, writer GIDs). ros2-client keeps
/// the writer list private; its serde form (the message's fields) has it.
pub fn participant_nodes(info: &ParticipantEntitiesInfo) -> (Gid, Vec<(String, Vec<Gid>)>) {
    let nodes = info
        .nodes()
        .iter()
        .filter_map(|n| {
            let v = serde_json::to_value(n).ok()?;
            let w: NodeWriters = serde_json::from_value(v).ok()?;
            let fqn = if w.node_namespace == "/" || w.node_namespace.is_empty() {
                format!("/{}", w.node_name)
            } else {
                format!("{}/{}", w.node_namespace, w.node_name)
            };
            let gids = w.writer_gid_seq.iter().map(to16).collect();
            Some((fqn, gids))
        })
        .collect();
    (info.gid().to_bytes16(), nodes)
}

fn to16(g: &[u8; ros2_client::gid::GID_LENGTH]) -> Gid {
    let mut out = [0u8; 16];
    let n = g.len().min(16);
    out[..n].copy_from_slice(&g[..n]);
    out
}
