//! The DDS side of the standard interfaces (`io: standard`): the subscriptions, the output
//! publisher and the `~/start_episode` / `~/end_episode` servers, merged into one stream of
//! [`StdEvent`]s for the arbiter's select loop. Nothing decides here: messages go through the
//! DDS-free adapters of [`super::standard_io`] to [`super::standard_node::StandardFront`].

use std::pin::Pin;

use futures::stream::{self, Stream, StreamExt};
use ros2_client::{
    MessageInfo, Name, Node, Publisher, RmwRequestId, Server, ServiceMapping, ServiceTypeName,
    Subscription,
};

use super::args::{NodeIdentity, Remap};
use super::standard_io::{
    AdapterError, CommandAdapter, CommandType, StandardConfig, StateAdapter, StateType, StdCommand,
};
use super::standard_node::Answer;
use super::{publisher, qos, subscription, RosError};
use crate::msgs::{
    Bool, Float64, Float64MultiArray, JointState, TriggerRequest, TriggerResponse, Twist,
    TwistStamped,
};

/// A message's DDS source timestamp in ns.
fn sent(i: &MessageInfo) -> Option<i64> {
    i.source_timestamp().map(|t| t.to_nanos())
}

/// One standard-interface input, adapted.
#[derive(Debug)]
pub enum StdEvent {
    /// A state, and its DDS source timestamp (ns).
    State(Result<Vec<f64>, AdapterError>, Option<i64>),
    Novice(Vec<f64>, Option<i64>),
    Expert(Vec<f64>, Option<i64>),
    Lock(bool),
    Return(f64),
    StartEpisode(RmwRequestId),
    EndEpisode(RmwRequestId),
    /// A message that did not decode: the input, the error.
    Malformed(&'static str, String),
}

enum StateSub {
    Joint(Subscription<JointState>),
    Array(Subscription<Float64MultiArray>),
}

enum CmdSub {
    Array(Subscription<Float64MultiArray>),
    Twist(Subscription<Twist>),
    Stamped(Subscription<TwistStamped>),
}

enum CmdPub {
    Array(Publisher<Float64MultiArray>),
    Twist(Publisher<Twist>),
    Stamped(Publisher<TwistStamped>),
}

/// The output: the arbiter's command as the controller takes it.
pub struct StdPublisher {
    publisher: CmdPub,
    adapter: CommandAdapter,
    frame_id: String,
}

impl StdPublisher {
    pub fn publish(&self, data: &[f64]) {
        if let Err(e) = send(
            &self.publisher,
            self.adapter.to_message(data, &self.frame_id),
        ) {
            log::error!("publishing a command: {e}");
        }
    }
}

fn send(publisher: &CmdPub, msg: StdCommand) -> Result<(), String> {
    match (publisher, msg) {
        (CmdPub::Array(p), StdCommand::Array(m)) => p.publish(m).map_err(|e| format!("{e:?}")),
        (CmdPub::Twist(p), StdCommand::Twist(m)) => p.publish(m).map_err(|e| format!("{e:?}")),
        (CmdPub::Stamped(p), StdCommand::TwistStamped(m)) => {
            p.publish(m).map_err(|e| format!("{e:?}"))
        }
        _ => Err("command type and publisher differ".to_owned()),
    }
}

/// The subscriptions and servers of one DDS side.
pub struct StdSide {
    state: StateSub,
    novice: CmdSub,
    expert: CmdSub,
    lock: Option<Subscription<Bool>>,
    episode_return: Subscription<Float64>,
    start: Server<TriggerRequest, TriggerResponse>,
    end: Server<TriggerRequest, TriggerResponse>,
    state_adapter: StateAdapter,
    command_adapter: CommandAdapter,
    /// Resolved names, for the log.
    pub names: Vec<String>,
}

type Events<'a> = Pin<Box<dyn Stream<Item = StdEvent> + 'a>>;

fn cmd_sub(
    n: &mut Node,
    id: &NodeIdentity,
    remaps: &[Remap],
    topic: &str,
    kind: CommandType,
) -> Result<(String, CmdSub), RosError> {
    let q = qos::reliable(qos::COMMAND_DEPTH);
    Ok(match kind {
        CommandType::Float64Array => {
            let (t, s) = subscription::<Float64MultiArray>(n, id, remaps, topic, q)?;
            (t, CmdSub::Array(s))
        }
        CommandType::Twist => {
            let (t, s) = subscription::<Twist>(n, id, remaps, topic, q)?;
            (t, CmdSub::Twist(s))
        }
        CommandType::TwistStamped => {
            let (t, s) = subscription::<TwistStamped>(n, id, remaps, topic, q)?;
            (t, CmdSub::Stamped(s))
        }
    })
}

fn server(
    n: &mut Node,
    id: &NodeIdentity,
    remaps: &[Remap],
    name: &str,
) -> Result<(String, Server<TriggerRequest, TriggerResponse>), RosError> {
    let full = id.resolve(name, remaps)?;
    let parsed = Name::parse(&full).map_err(|e| RosError::Name(format!("{full}: {e}")))?;
    let q = qos::reliable(qos::COMMAND_DEPTH);
    let s = n
        .create_server::<TriggerRequest, TriggerResponse>(
            ServiceMapping::Enhanced,
            &parsed,
            &ServiceTypeName::new("std_srvs", "Trigger"),
            q.clone(),
            q,
        )
        .map_err(RosError::dds)?;
    Ok((full, s))
}

impl StdSide {
    /// Creates the endpoints on `n`.
    pub fn open(
        n: &mut Node,
        id: &NodeIdentity,
        remaps: &[Remap],
        cfg: &StandardConfig,
        frame_id: &str,
    ) -> Result<(StdSide, StdPublisher), RosError> {
        let mut names = Vec::new();
        let sq = qos::reliable(qos::OBSERVATION_DEPTH);
        let state = match cfg.state.kind {
            StateType::JointState => {
                let (t, s) = subscription::<JointState>(n, id, remaps, &cfg.state_topic, sq)?;
                names.push(t);
                StateSub::Joint(s)
            }
            StateType::Float64Array => {
                let (t, s) =
                    subscription::<Float64MultiArray>(n, id, remaps, &cfg.state_topic, sq)?;
                names.push(t);
                StateSub::Array(s)
            }
        };
        let (t, novice) = cmd_sub(n, id, remaps, &cfg.novice_topic, cfg.command.kind)?;
        names.push(t);
        let (t, expert) = cmd_sub(n, id, remaps, &cfg.expert_topic, cfg.command.kind)?;
        names.push(t);
        let lock = match &cfg.lock_topic {
            Some(topic) => {
                let (t, s) =
                    subscription::<Bool>(n, id, remaps, topic, qos::reliable(qos::COMMAND_DEPTH))?;
                names.push(t);
                Some(s)
            }
            None => None,
        };
        let (t, episode_return) = subscription::<Float64>(
            n,
            id,
            remaps,
            &cfg.return_topic,
            qos::reliable(qos::EPISODE_DEPTH),
        )?;
        names.push(t);
        let (t, start) = server(n, id, remaps, "~/start_episode")?;
        names.push(t);
        let (t, end) = server(n, id, remaps, "~/end_episode")?;
        names.push(t);
        let cq = qos::reliable(qos::COMMAND_DEPTH);
        let topic = cfg.command_topic.as_str();
        let (t, publisher) = match cfg.command.kind {
            CommandType::Float64Array => {
                let (t, p) = publisher::<Float64MultiArray>(n, id, remaps, topic, cq)?;
                (t, CmdPub::Array(p))
            }
            CommandType::Twist => {
                let (t, p) = publisher::<Twist>(n, id, remaps, topic, cq)?;
                (t, CmdPub::Twist(p))
            }
            CommandType::TwistStamped => {
                let (t, p) = publisher::<TwistStamped>(n, id, remaps, topic, cq)?;
                (t, CmdPub::Stamped(p))
            }
        };
        names.push(t);
        let side = StdSide {
            state,
            novice,
            expert,
            lock,
            episode_return,
            start,
            end,
            state_adapter: cfg.state.clone(),
            command_adapter: cfg.command,
            names,
        };
        let out = StdPublisher {
            publisher,
            adapter: cfg.command,
            frame_id: frame_id.to_owned(),
        };
        Ok((side, out))
    }

    /// Every input as one stream (borrows this side).
    pub fn events(&self) -> impl Stream<Item = StdEvent> + Unpin + '_ {
        let sa = &self.state_adapter;
        let mut all: Vec<Events<'_>> = Vec::new();
        all.push(match &self.state {
            StateSub::Joint(s) => Box::pin(s.async_stream().map(move |r| match r {
                Ok((m, i)) => StdEvent::State(sa.from_joint_state(&m), sent(&i)),
                Err(e) => StdEvent::Malformed("state", format!("{e:?}")),
            })),
            StateSub::Array(s) => Box::pin(s.async_stream().map(move |r| match r {
                Ok((m, i)) => StdEvent::State(sa.from_array(&m), sent(&i)),
                Err(e) => StdEvent::Malformed("state", format!("{e:?}")),
            })),
        });
        all.push(self.commands(&self.novice, true));
        all.push(self.commands(&self.expert, false));
        if let Some(l) = &self.lock {
            all.push(Box::pin(l.async_stream().map(|r| match r {
                Ok((m, _)) => StdEvent::Lock(m.data),
                Err(e) => StdEvent::Malformed("lock", format!("{e:?}")),
            })));
        }
        all.push(Box::pin(self.episode_return.async_stream().map(
            |r| match r {
                Ok((m, _)) => StdEvent::Return(m.data),
                Err(e) => StdEvent::Malformed("episode return", format!("{e:?}")),
            },
        )));
        all.push(Box::pin(self.start.receive_request_stream().map(
            |r| match r {
                Ok((id, _)) => StdEvent::StartEpisode(id),
                Err(e) => StdEvent::Malformed("start_episode request", format!("{e:?}")),
            },
        )));
        all.push(Box::pin(self.end.receive_request_stream().map(
            |r| match r {
                Ok((id, _)) => StdEvent::EndEpisode(id),
                Err(e) => StdEvent::Malformed("end_episode request", format!("{e:?}")),
            },
        )));
        stream::select_all(all)
    }

    fn commands<'a>(&'a self, sub: &'a CmdSub, novice: bool) -> Events<'a> {
        let a = &self.command_adapter;
        let what = if novice {
            "novice command"
        } else {
            "expert command"
        };
        let wrap = move |d: Vec<f64>, i: &MessageInfo| {
            if novice {
                StdEvent::Novice(d, sent(i))
            } else {
                StdEvent::Expert(d, sent(i))
            }
        };
        match sub {
            CmdSub::Array(s) => Box::pin(s.async_stream().map(move |r| match r {
                Ok((m, i)) => wrap(a.from_array(&m), &i),
                Err(e) => StdEvent::Malformed(what, format!("{e:?}")),
            })),
            CmdSub::Twist(s) => Box::pin(s.async_stream().map(move |r| match r {
                Ok((m, i)) => wrap(a.from_twist(&m), &i),
                Err(e) => StdEvent::Malformed(what, format!("{e:?}")),
            })),
            CmdSub::Stamped(s) => Box::pin(s.async_stream().map(move |r| match r {
                Ok((m, i)) => wrap(a.from_twist(&m.twist), &i),
                Err(e) => StdEvent::Malformed(what, format!("{e:?}")),
            })),
        }
    }

    /// Answers a `~/start_episode` (`start`) or `~/end_episode` request.
    pub fn answer(&self, start: bool, id: RmwRequestId, a: Answer) {
        let server = if start { &self.start } else { &self.end };
        let resp = TriggerResponse {
            success: a.success,
            message: a.message,
        };
        if let Err(e) = server.send_response(id, resp) {
            log::error!("answering an episode service request: {e:?}");
        }
    }
}

impl StdSide {
    /// Resolves once the expert's command publisher is matched (the startup wait).
    pub fn wait_for_expert<'a>(
        &'a self,
        node: &'a Node,
    ) -> Pin<Box<dyn std::future::Future<Output = ()> + Send + 'a>> {
        match &self.expert {
            CmdSub::Array(s) => Box::pin(s.wait_for_publisher(node)),
            CmdSub::Twist(s) => Box::pin(s.wait_for_publisher(node)),
            CmdSub::Stamped(s) => Box::pin(s.wait_for_publisher(node)),
        }
    }
}

/// A state message as it came (the novice adapts it once it knows its policy's size).
pub enum StateMsg {
    Joint(JointState),
    Array(Float64MultiArray),
}

impl StateMsg {
    pub fn adapt(&self, a: &StateAdapter) -> Result<Vec<f64>, AdapterError> {
        match self {
            StateMsg::Joint(m) => a.from_joint_state(m),
            StateMsg::Array(m) => a.from_array(m),
        }
    }
}

/// `bagger novice`'s io-standard side: the state subscription and the command publisher.
pub struct NoviceSide {
    state: StateSub,
    publisher: CmdPub,
    kind: CommandType,
    frame_id: String,
    /// Resolved state and command topics.
    pub names: (String, String),
}

impl NoviceSide {
    #[allow(clippy::too_many_arguments)]
    pub fn open(
        n: &mut Node,
        id: &NodeIdentity,
        remaps: &[Remap],
        state: &StateAdapter,
        state_topic: &str,
        command: CommandType,
        command_topic: &str,
        frame_id: &str,
    ) -> Result<NoviceSide, RosError> {
        let sq = qos::reliable(qos::OBSERVATION_DEPTH);
        let (st, state) = match state.kind {
            StateType::JointState => {
                let (t, s) = subscription::<JointState>(n, id, remaps, state_topic, sq)?;
                (t, StateSub::Joint(s))
            }
            StateType::Float64Array => {
                let (t, s) = subscription::<Float64MultiArray>(n, id, remaps, state_topic, sq)?;
                (t, StateSub::Array(s))
            }
        };
        let cq = qos::reliable(qos::COMMAND_DEPTH);
        let (ct, publisher) = match command {
            CommandType::Float64Array => {
                let (t, p) = publisher::<Float64MultiArray>(n, id, remaps, command_topic, cq)?;
                (t, CmdPub::Array(p))
            }
            CommandType::Twist => {
                let (t, p) = publisher::<Twist>(n, id, remaps, command_topic, cq)?;
                (t, CmdPub::Twist(p))
            }
            CommandType::TwistStamped => {
                let (t, p) = publisher::<TwistStamped>(n, id, remaps, command_topic, cq)?;
                (t, CmdPub::Stamped(p))
            }
        };
        Ok(NoviceSide {
            state,
            publisher,
            kind: command,
            frame_id: frame_id.to_owned(),
            names: (st, ct),
        })
    }

    /// The state messages (`Err`: one that did not decode).
    pub fn states(&self) -> Pin<Box<dyn Stream<Item = Result<StateMsg, String>> + '_>> {
        match &self.state {
            StateSub::Joint(s) => Box::pin(s.async_stream().map(|r| match r {
                Ok((m, _)) => Ok(StateMsg::Joint(m)),
                Err(e) => Err(format!("{e:?}")),
            })),
            StateSub::Array(s) => Box::pin(s.async_stream().map(|r| match r {
                Ok((m, _)) => Ok(StateMsg::Array(m)),
                Err(e) => Err(format!("{e:?}")),
            })),
        }
    }

    /// Publishes command `data` in the configured type.
    pub fn publish(&self, data: &[f64]) -> Result<(), String> {
        let adapter = CommandAdapter::new(self.kind, data.len())?;
        send(&self.publisher, adapter.to_message(data, &self.frame_id))
    }
}
