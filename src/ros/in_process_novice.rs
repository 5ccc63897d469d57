//! `novice: in_process`: the arbiter runs its own novice policy on each observation, as
//! `bagger novice` would, without the DDS hop (observation -> novice node -> arbiter). The
//! command is what `bagger novice` publishes for the same observation and policy: the
//! observation's episode and step, the model's version, the policy's clipped action.

use crate::core::model::Model;
use crate::msgs::{Command, Header, Observation};

/// The novice's command for `obs` under `model`; `None` for an observation the policy cannot
/// take (wrong length, not finite), for which `bagger novice` publishes nothing either.
pub fn novice_command(model: &Model, obs: &Observation, scratch: &mut Vec<f64>) -> Option<Command> {
    let policy = &model.novice;
    if obs.data.len() != policy.obs_dim() || obs.data.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let mut data = vec![0.0; policy.act_dim()];
    policy.act_into(&obs.data, &mut data, scratch).ok()?;
    Some(Command {
        header: Header {
            stamp: crate::msgs::Time::now(),
            frame_id: obs.header.frame_id.clone(),
        },
        episode: obs.episode,
        step: obs.step,
        model_version: model.version,
        data,
    })
}
