//! The standard ROS 2 interfaces of the arbiter and the novice (`io: standard`, issue 12): the
//! parameters that choose them, and the adapters between their messages and the state and
//! command vectors the arbiter works on. No DDS here: [`super::standard_node`] holds the tick
//! and matching logic, `arbiter_dds.rs` / `standard_dds.rs` only subscribe and publish.
//!
//! State: sensor_msgs/JointState (the `state_fields` of the `state_joints`, field after field:
//! all positions, then all velocities, then all efforts) or std_msgs/Float64MultiArray (its
//! data as it is). Commands (novice, expert and the output): std_msgs/Float64MultiArray (data
//! = the command, as forward_command_controller takes it), geometry_msgs/Twist or TwistStamped
//! (2 numbers: linear.x, angular.z, a differential drive; 3: linear.x, linear.y, angular.z; 6:
//! linear xyz then angular xyz).

use std::time::Duration;

use ros2_client::ParameterValue;
use thiserror::Error;

use super::params::{Constraint, ParamError, ParamSet, ParamSpec, Range};
use super::RosError;
use crate::msgs::{
    Float64MultiArray, Header, JointState, MultiArrayDimension, MultiArrayLayout, Twist,
    TwistStamped, Vector3,
};

/// A state or command message that does not give a usable vector.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AdapterError {
    #[error("JointState has no joint {0:?} (state_joints names it)")]
    MissingJoint(String),
    #[error("JointState {field} has {got} values for {names} names")]
    FieldLength {
        field: &'static str,
        got: usize,
        names: usize,
    },
    #[error("JointState names joint {0:?} twice")]
    DuplicateJoint(String),
    #[error("{what} is not finite ({value})")]
    NotFinite { what: String, value: f64 },
    #[error("{what} has {got} values, expected {want}")]
    WrongLength {
        what: &'static str,
        got: usize,
        want: usize,
    },
}

/// Which protocol the arbiter speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Io {
    /// bagger_msgs with (episode, step) stamps (README, "Running the arbiter next to your own
    /// controller").
    Bagger,
    /// Standard messages, no stamps (README, "Next to ros2_control").
    Standard,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateType {
    JointState,
    Float64Array,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateField {
    Position,
    Velocity,
    Effort,
}

impl StateField {
    fn parse(s: &str) -> Option<StateField> {
        match s {
            "position" => Some(StateField::Position),
            "velocity" => Some(StateField::Velocity),
            "effort" => Some(StateField::Effort),
            _ => None,
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            StateField::Position => "position",
            StateField::Velocity => "velocity",
            StateField::Effort => "effort",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandType {
    Float64Array,
    Twist,
    TwistStamped,
}

/// When the arbiter decides a step in standard mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tick {
    /// On every state message: the step waits for the first novice and expert commands after
    /// it (the timeouts, and `step_deadline_ms` in realtime mode).
    State,
    /// On a timer at `control_rate_hz`: the latest state and the freshest commands within their
    /// timeouts, decided at once.
    Timer,
}

/// State message -> state vector.
#[derive(Debug, Clone, PartialEq)]
pub struct StateAdapter {
    pub kind: StateType,
    /// The joint order (empty: the message's order).
    pub joints: Vec<String>,
    pub fields: Vec<StateField>,
    /// The vector's length (obs_dim).
    pub dim: usize,
}

impl StateAdapter {
    /// The state vector of a JointState: for each field, its values in joint order.
    pub fn from_joint_state(&self, js: &JointState) -> Result<Vec<f64>, AdapterError> {
        let n = js.name.len();
        let order: Vec<usize> = if self.joints.is_empty() {
            (0..n).collect()
        } else {
            let mut idx = Vec::with_capacity(self.joints.len());
            for j in &self.joints {
                let mut found = js.name.iter().enumerate().filter(|(_, x)| *x == j);
                match (found.next(), found.next()) {
                    (Some((i, _)), None) => idx.push(i),
                    (Some(_), Some(_)) => return Err(AdapterError::DuplicateJoint(j.clone())),
                    (None, _) => return Err(AdapterError::MissingJoint(j.clone())),
                }
            }
            idx
        };
        let mut out = Vec::with_capacity(self.dim);
        for f in &self.fields {
            let values = match f {
                StateField::Position => &js.position,
                StateField::Velocity => &js.velocity,
                StateField::Effort => &js.effort,
            };
            if values.len() != n {
                return Err(AdapterError::FieldLength {
                    field: f.as_str(),
                    got: values.len(),
                    names: n,
                });
            }
            for &i in &order {
                let v = values[i];
                if !v.is_finite() {
                    return Err(AdapterError::NotFinite {
                        what: format!("{} of {}", f.as_str(), js.name[i]),
                        value: v,
                    });
                }
                out.push(v);
            }
        }
        check_len("the state", out.len(), self.dim)?;
        Ok(out)
    }

    /// The state vector of a Float64MultiArray: its data.
    pub fn from_array(&self, a: &Float64MultiArray) -> Result<Vec<f64>, AdapterError> {
        check_len("the state", a.data.len(), self.dim)?;
        check_finite("the state", &a.data)?;
        Ok(a.data.clone())
    }
}

fn check_len(what: &'static str, got: usize, want: usize) -> Result<(), AdapterError> {
    if got == want {
        Ok(())
    } else {
        Err(AdapterError::WrongLength { what, got, want })
    }
}

fn check_finite(what: &str, xs: &[f64]) -> Result<(), AdapterError> {
    match xs.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(AdapterError::NotFinite {
            what: format!("{what} element {i}"),
            value: xs[i],
        }),
        None => Ok(()),
    }
}

/// A command in one of the standard types.
#[derive(Debug, Clone, PartialEq)]
pub enum StdCommand {
    Array(Float64MultiArray),
    Twist(Twist),
    TwistStamped(TwistStamped),
}

/// Command vector <-> command message. Validation (NaN, bounds) stays with the arbiter, which
/// names the bad input in its Decision; the adapter only maps the numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandAdapter {
    pub kind: CommandType,
    pub dim: usize,
}

impl CommandAdapter {
    /// Checks that `dim` numbers fit `kind` (a Twist carries 2, 3 or 6).
    pub fn new(kind: CommandType, dim: usize) -> Result<CommandAdapter, String> {
        if kind != CommandType::Float64Array && ![2, 3, 6].contains(&dim) {
            return Err(format!(
                "a Twist command carries 2 (linear.x, angular.z), 3 (linear.x, linear.y, angular.z) or 6 numbers; act_dim is {dim}"
            ));
        }
        Ok(CommandAdapter { kind, dim })
    }

    pub fn from_array(&self, a: &Float64MultiArray) -> Vec<f64> {
        a.data.clone()
    }

    pub fn from_twist(&self, t: &Twist) -> Vec<f64> {
        let (l, a) = (t.linear, t.angular);
        match self.dim {
            2 => vec![l.x, a.z],
            3 => vec![l.x, l.y, a.z],
            _ => vec![l.x, l.y, l.z, a.x, a.y, a.z],
        }
    }

    /// The message for command `data` (of `dim` numbers: the arbiter's output).
    pub fn to_message(&self, data: &[f64], frame_id: &str) -> StdCommand {
        let at = |i: usize| data.get(i).copied().unwrap_or(0.0);
        let twist = || match self.dim {
            2 => Twist {
                linear: Vector3 {
                    x: at(0),
                    ..Vector3::default()
                },
                angular: Vector3 {
                    z: at(1),
                    ..Vector3::default()
                },
            },
            3 => Twist {
                linear: Vector3 {
                    x: at(0),
                    y: at(1),
                    z: 0.0,
                },
                angular: Vector3 {
                    z: at(2),
                    ..Vector3::default()
                },
            },
            _ => Twist {
                linear: Vector3 {
                    x: at(0),
                    y: at(1),
                    z: at(2),
                },
                angular: Vector3 {
                    x: at(3),
                    y: at(4),
                    z: at(5),
                },
            },
        };
        match self.kind {
            CommandType::Float64Array => StdCommand::Array(Float64MultiArray {
                layout: MultiArrayLayout {
                    dim: vec![MultiArrayDimension {
                        label: String::new(),
                        size: data.len() as u32,
                        stride: data.len() as u32,
                    }],
                    data_offset: 0,
                },
                data: data.to_vec(),
            }),
            CommandType::Twist => StdCommand::Twist(twist()),
            CommandType::TwistStamped => StdCommand::TwistStamped(TwistStamped {
                header: Header::now(frame_id),
                twist: twist(),
            }),
        }
    }
}

/// The standard-interface settings (parameters `io` ... `lock_timeout_ms`).
#[derive(Debug, Clone, PartialEq)]
pub struct StandardConfig {
    pub io: Io,
    pub state: StateAdapter,
    pub state_topic: String,
    pub command: CommandAdapter,
    pub novice_topic: String,
    pub expert_topic: String,
    pub command_topic: String,
    pub tick: Tick,
    pub control_period: Duration,
    /// Timer tick: a state older than this is stale (the safe command goes out).
    pub state_timeout: Duration,
    /// None: no lock.
    pub lock_topic: Option<String>,
    pub lock_timeout: Duration,
    pub return_topic: String,
}

/// The parameters of the standard interfaces, shared by the arbiter and (the state and
/// command ones) the novice.
pub fn param_specs(for_arbiter: bool) -> Vec<ParamSpec> {
    use ParameterValue as P;
    let s = |name, default, constraint, description| ParamSpec {
        name,
        default,
        description,
        runtime: false,
        constraint,
    };
    let ms = |r: Range| Constraint::Number {
        range: r,
        unit: "ms",
    };
    let mut v = vec![
        s(
            "io",
            P::String("bagger".into()),
            Constraint::OneOf(&["bagger", "standard"]),
            "bagger: bagger_msgs stamped with (episode, step); standard: JointState / Float64MultiArray / Twist, no stamps",
        ),
        s(
            "state_type",
            P::String("joint_state".into()),
            Constraint::OneOf(&["joint_state", "float64_array"]),
            "io standard: the state message (sensor_msgs/JointState or std_msgs/Float64MultiArray)",
        ),
        s(
            "state_topic",
            P::String("/joint_states".into()),
            Constraint::Any,
            "io standard: the state topic",
        ),
        s(
            "state_joints",
            P::StringArray(vec![]),
            Constraint::Any,
            "io standard, joint_state: the joint order of the state (empty: the message's order)",
        ),
        s(
            "state_fields",
            P::StringArray(vec!["position".into(), "velocity".into()]),
            Constraint::Any,
            "io standard, joint_state: fields of the state, each over every joint (position, velocity, effort)",
        ),
        s(
            "command_type",
            P::String("float64_array".into()),
            Constraint::OneOf(&["float64_array", "twist", "twist_stamped"]),
            "io standard: novice, expert and output commands (Float64MultiArray, Twist, TwistStamped)",
        ),
        s(
            "novice_topic",
            P::String("novice/commands".into()),
            Constraint::Any,
            "io standard: the novice's commands",
        ),
    ];
    if for_arbiter {
        v.extend([
            s(
                "expert_topic",
                P::String("expert/commands".into()),
                Constraint::Any,
                "io standard: the expert's commands",
            ),
            s(
                "command_topic",
                P::String("/forward_effort_controller/commands".into()),
                Constraint::Any,
                "io standard: the output command, one per tick (the controller's topic)",
            ),
            s(
                "tick",
                P::String("state".into()),
                Constraint::OneOf(&["state", "timer"]),
                "io standard: decide on each state message, or on a timer at control_rate_hz",
            ),
            s(
                "control_rate_hz",
                P::Double(50.0),
                Constraint::num(Range::closed(0.1, 10_000.0)),
                "io standard, tick timer: the control rate",
            ),
            s(
                "state_timeout_ms",
                P::Double(100.0),
                ms(Range::above(0.0, super::arbiter_params::MAX_MS)),
                "io standard, tick timer: a state older than this is stale (the safe command goes out)",
            ),
            s(
                "lock_topic",
                P::String(String::new()),
                Constraint::Any,
                "io standard: std_msgs/Bool lock: the safe command while true or silent (empty: no lock)",
            ),
            s(
                "lock_timeout_ms",
                P::Double(500.0),
                ms(Range::above(0.0, super::arbiter_params::MAX_MS)),
                "io standard: the lock's publisher silent this long (or never heard) = locked",
            ),
            s(
                "episode_return_topic",
                P::String("episode_return".into()),
                Constraint::Any,
                "io standard: std_msgs/Float64, the return ~/end_episode reports (the latest since ~/start_episode)",
            ),
        ]);
    }
    v
}

fn bad(name: &str, what: String) -> RosError {
    RosError::Params(ParamError::Value {
        name: name.to_owned(),
        what,
    })
}

fn strings(p: &ParamSet, name: &str) -> Result<Vec<String>, RosError> {
    match p.get(name) {
        Some(ParameterValue::StringArray(a)) => Ok(a.clone()),
        other => Err(bad(
            name,
            format!(
                "expected a string array, got {}",
                other.map(super::params::value_text).unwrap_or_default()
            ),
        )),
    }
}

fn string(p: &ParamSet, name: &str) -> Result<String, RosError> {
    Ok(p.string(name)?)
}

fn millis(p: &ParamSet, name: &str) -> Result<Duration, RosError> {
    let v = p.f64(name)?;
    Duration::try_from_secs_f64(v / 1e3).map_err(|e| bad(name, format!("{v} ms: {e}")))
}

/// The state adapter from the parameters; `obs_dim` 0 (the novice: its policy's) skips the
/// check against the joints and fields.
pub fn state_adapter(p: &ParamSet, obs_dim: usize) -> Result<StateAdapter, RosError> {
    let kind = match string(p, "state_type")?.as_str() {
        "float64_array" => StateType::Float64Array,
        _ => StateType::JointState,
    };
    let joints = strings(p, "state_joints")?;
    let mut fields = Vec::new();
    for f in strings(p, "state_fields")? {
        let field = StateField::parse(&f).ok_or_else(|| {
            bad(
                "state_fields",
                format!("{f:?} is not one of position|velocity|effort"),
            )
        })?;
        if fields.contains(&field) {
            return Err(bad("state_fields", format!("{f} given twice")));
        }
        fields.push(field);
    }
    if kind == StateType::JointState {
        if fields.is_empty() {
            return Err(bad("state_fields", "empty: name at least one field".into()));
        }
        if obs_dim > 0 && !joints.is_empty() && joints.len() * fields.len() != obs_dim {
            return Err(bad(
                "state_joints, state_fields, obs_dim",
                format!(
                    "{} joints x {} fields = {} numbers, obs_dim is {obs_dim}",
                    joints.len(),
                    fields.len(),
                    joints.len() * fields.len()
                ),
            ));
        }
    }
    Ok(StateAdapter {
        kind,
        joints,
        fields,
        dim: obs_dim,
    })
}

/// The `command_type` parameter.
pub fn command_type(p: &ParamSet) -> Result<CommandType, RosError> {
    Ok(match string(p, "command_type")?.as_str() {
        "twist" => CommandType::Twist,
        "twist_stamped" => CommandType::TwistStamped,
        _ => CommandType::Float64Array,
    })
}

/// The state adapter and the command adapter from the parameters.
pub fn state_and_command(
    p: &ParamSet,
    obs_dim: usize,
    act_dim: usize,
) -> Result<(StateAdapter, CommandAdapter), RosError> {
    let state = state_adapter(p, obs_dim)?;
    let command = CommandAdapter::new(command_type(p)?, act_dim)
        .map_err(|e| bad("command_type, act_dim", e))?;
    Ok((state, command))
}

/// `io` from the parameters.
pub fn io(p: &ParamSet) -> Result<Io, RosError> {
    Ok(match string(p, "io")?.as_str() {
        "standard" => Io::Standard,
        _ => Io::Bagger,
    })
}

impl StandardConfig {
    /// The arbiter's standard-interface settings, checked against `obs_dim` and `act_dim`.
    pub fn from_params(
        p: &ParamSet,
        obs_dim: usize,
        act_dim: usize,
    ) -> Result<StandardConfig, RosError> {
        let (state, command) = state_and_command(p, obs_dim, act_dim)?;
        let tick = match string(p, "tick")?.as_str() {
            "timer" => Tick::Timer,
            _ => Tick::State,
        };
        let rate = p.f64("control_rate_hz")?;
        let control_period = Duration::try_from_secs_f64(1.0 / rate)
            .map_err(|e| bad("control_rate_hz", format!("{rate}: {e}")))?;
        let lock = string(p, "lock_topic")?;
        let mut topics = Vec::new();
        for name in [
            "state_topic",
            "novice_topic",
            "expert_topic",
            "command_topic",
            "episode_return_topic",
        ] {
            let t = string(p, name)?;
            if t.is_empty() {
                return Err(bad(name, "empty: a topic name is needed".into()));
            }
            topics.push(t);
        }
        let [state_topic, novice_topic, expert_topic, command_topic, return_topic]: [String; 5] =
            topics
                .try_into()
                .map_err(|_| bad("state_topic", "internal: topic list".into()))?;
        Ok(StandardConfig {
            io: io(p)?,
            state,
            state_topic,
            command,
            novice_topic,
            expert_topic,
            command_topic,
            tick,
            control_period,
            state_timeout: millis(p, "state_timeout_ms")?,
            lock_topic: (!lock.is_empty()).then_some(lock),
            lock_timeout: millis(p, "lock_timeout_ms")?,
            return_topic,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reacher() -> StateAdapter {
        StateAdapter {
            kind: StateType::JointState,
            joints: ["joint0", "joint1", "target_x", "target_y"]
                .map(String::from)
                .to_vec(),
            fields: vec![StateField::Position, StateField::Velocity],
            dim: 8,
        }
    }

    fn js(names: &[&str], pos: &[f64], vel: &[f64]) -> JointState {
        JointState {
            name: names.iter().map(|s| s.to_string()).collect(),
            position: pos.to_vec(),
            velocity: vel.to_vec(),
            effort: vec![0.0; names.len()],
            ..JointState::default()
        }
    }

    #[test]
    fn joint_state_in_the_configured_order() {
        // The message lists the joints in another order than state_joints.
        let m = js(
            &["target_y", "joint1", "joint0", "target_x"],
            &[4.0, 2.0, 1.0, 3.0],
            &[0.4, 0.2, 0.1, 0.3],
        );
        assert_eq!(
            reacher().from_joint_state(&m).unwrap(),
            [1.0, 2.0, 3.0, 4.0, 0.1, 0.2, 0.3, 0.4]
        );
        // Empty state_joints: the message's order.
        let a = StateAdapter {
            joints: vec![],
            ..reacher()
        };
        assert_eq!(
            a.from_joint_state(&m).unwrap(),
            [4.0, 2.0, 1.0, 3.0, 0.4, 0.2, 0.1, 0.3]
        );
        let effort = StateAdapter {
            fields: vec![StateField::Effort],
            dim: 4,
            ..reacher()
        };
        assert_eq!(effort.from_joint_state(&m).unwrap(), [0.0; 4]);
    }

    #[test]
    fn joint_state_errors_name_the_problem() {
        let a = reacher();
        let missing = js(&["joint0", "joint1", "target_x"], &[0.0; 3], &[0.0; 3]);
        let e = a.from_joint_state(&missing).unwrap_err();
        assert_eq!(e, AdapterError::MissingJoint("target_y".into()));
        assert_eq!(
            e.to_string(),
            "JointState has no joint \"target_y\" (state_joints names it)"
        );
        let names = ["joint0", "joint1", "target_x", "target_y"];
        let nan = js(&names, &[0.0, f64::NAN, 0.0, 0.0], &[0.0; 4]);
        assert_eq!(
            a.from_joint_state(&nan).unwrap_err().to_string(),
            "position of joint1 is not finite (NaN)"
        );
        let short = js(&names, &[0.0; 4], &[0.0; 3]);
        assert_eq!(
            a.from_joint_state(&short).unwrap_err(),
            AdapterError::FieldLength {
                field: "velocity",
                got: 3,
                names: 4
            }
        );
        let twice = js(
            &["joint0", "joint0", "joint1", "target_x", "target_y"],
            &[0.0; 5],
            &[0.0; 5],
        );
        assert_eq!(
            a.from_joint_state(&twice).unwrap_err(),
            AdapterError::DuplicateJoint("joint0".into())
        );
        // Message order with a sixth joint: 12 numbers for obs_dim 8.
        let open = StateAdapter {
            joints: vec![],
            ..reacher()
        };
        let six = js(&["a", "b", "c", "d", "e", "f"], &[0.0; 6], &[0.0; 6]);
        assert_eq!(
            open.from_joint_state(&six).unwrap_err().to_string(),
            "the state has 12 values, expected 8"
        );
    }

    #[test]
    fn float64_array_state() {
        let a = StateAdapter {
            kind: StateType::Float64Array,
            joints: vec![],
            fields: vec![],
            dim: 3,
        };
        let m = |d: Vec<f64>| Float64MultiArray {
            data: d,
            ..Float64MultiArray::default()
        };
        assert_eq!(
            a.from_array(&m(vec![1.0, 2.0, 3.0])).unwrap(),
            [1.0, 2.0, 3.0]
        );
        assert!(matches!(
            a.from_array(&m(vec![1.0, 2.0])),
            Err(AdapterError::WrongLength {
                got: 2,
                want: 3,
                ..
            })
        ));
        assert_eq!(
            a.from_array(&m(vec![1.0, f64::INFINITY, 3.0]))
                .unwrap_err()
                .to_string(),
            "the state element 1 is not finite (inf)"
        );
    }

    #[test]
    fn twist_commands_round_trip() {
        for dim in [2, 3, 6] {
            let c = CommandAdapter::new(CommandType::Twist, dim).unwrap();
            let data: Vec<f64> = (1..=dim).map(|i| i as f64 * 0.5).collect();
            let StdCommand::Twist(t) = c.to_message(&data, "") else {
                panic!("not a twist");
            };
            assert_eq!(c.from_twist(&t), data, "dim {dim}");
        }
        let c = CommandAdapter::new(CommandType::Twist, 2).unwrap();
        let StdCommand::Twist(t) = c.to_message(&[0.3, -0.7], "") else {
            panic!()
        };
        assert_eq!((t.linear.x, t.angular.z, t.linear.y), (0.3, -0.7, 0.0));
        assert!(CommandAdapter::new(CommandType::TwistStamped, 4).is_err());
        let a = CommandAdapter::new(CommandType::Float64Array, 7).unwrap();
        let StdCommand::Array(m) = a.to_message(&[1.0; 7], "") else {
            panic!()
        };
        assert_eq!((m.data.len(), m.layout.dim[0].size), (7, 7));
        assert_eq!(a.from_array(&m), vec![1.0; 7]);
    }
}
