//! The arbiter's fleet topics on DDS (`learner: fleet`): publishers of `/fleet/queries` and
//! `/fleet/progress`, subscriptions to `/fleet/ack` and `/fleet/model`. Opened by
//! [`crate::ros::arbiter_dds`] beside its own topics; nothing here decides anything.

use futures::{Stream, StreamExt};
use ros2_client::{Node, Publisher, Subscription};

use crate::msgs::{FleetAck, FleetModel, FleetProgress, FleetQuery};
use crate::ros::args::{NodeIdentity, Remap};
use crate::ros::{publisher, qos, subscription, RosError};

/// The arbiter's fleet publishers.
pub struct FleetPubs {
    pub queries: Publisher<FleetQuery>,
    pub progress: Publisher<FleetProgress>,
}

/// The arbiter's fleet subscriptions.
pub struct FleetSubs {
    pub ack: Subscription<FleetAck>,
    pub model: Subscription<FleetModel>,
}

/// Opens the four fleet topics on `node` (absolute names: remapping still applies).
pub fn open(
    node: &mut Node,
    id: &NodeIdentity,
    remaps: &[Remap],
) -> Result<(FleetPubs, FleetSubs), RosError> {
    let (_, queries) = publisher::<FleetQuery>(
        node,
        id,
        remaps,
        super::QUERIES_TOPIC,
        qos::reliable(super::QUERIES_DEPTH),
    )?;
    let (_, progress) = publisher::<FleetProgress>(
        node,
        id,
        remaps,
        super::PROGRESS_TOPIC,
        qos::reliable(super::PROGRESS_DEPTH),
    )?;
    let (_, ack) = subscription::<FleetAck>(node, id, remaps, super::ACK_TOPIC, qos::latched())?;
    let (_, model) =
        subscription::<FleetModel>(node, id, remaps, super::MODEL_TOPIC, qos::latched())?;
    Ok((FleetPubs { queries, progress }, FleetSubs { ack, model }))
}

impl FleetPubs {
    pub fn query(&self, q: FleetQuery) {
        let seq = q.seq;
        if let Err(e) = self.queries.publish(q) {
            log::warn!("publishing fleet query {seq}: {e:?}");
        }
    }
    pub fn progress(&self, p: FleetProgress) {
        let e = p.episode;
        if let Err(err) = self.progress.publish(p) {
            log::error!("publishing the fleet progress of episode {e}: {err:?}");
        }
    }
}

/// The next item of an optional stream (never, without one).
pub async fn next_of<S: Stream + Unpin>(s: &mut Option<S>) -> Option<S::Item> {
    match s {
        Some(s) => s.next().await,
        None => std::future::pending().await,
    }
}
