//! Standard ROS 2 messages of a robot that does not speak `bagger_msgs` (issue 12, "standard
//! interfaces"): std_msgs/Bool and Float64, geometry_msgs/Vector3, Twist and TwistStamped, and
//! the std_srvs/Trigger service. Float64MultiArray and JointState live in the parent module
//! (replay reads them too). Same conventions as there: serde mirrors field for field, sequences
//! and strings bounded by [`super::limits`].

use serde::{Deserialize, Serialize};

use super::{bounded, Header, RosMessage, HEADER_DEPS};

/// std_msgs/Bool (a twist_mux-style lock).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Bool {
    pub data: bool,
}
impl RosMessage for Bool {
    const PACKAGE: &'static str = "std_msgs";
    const NAME: &'static str = "Bool";
    const DEFINITION: &'static str = "bool data\n";
    const FIELDS: &'static [(&'static str, &'static str)] = &[("bool", "data")];
    const DEPENDENCIES: &'static [&'static str] = &[];
}

/// std_msgs/Float64 (an episode's return).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Float64 {
    pub data: f64,
}
impl RosMessage for Float64 {
    const PACKAGE: &'static str = "std_msgs";
    const NAME: &'static str = "Float64";
    const DEFINITION: &'static str = "float64 data\n";
    const FIELDS: &'static [(&'static str, &'static str)] = &[("float64", "data")];
    const DEPENDENCIES: &'static [&'static str] = &[];
}

pub(super) const VECTOR3_DEF: &str = "\
float64 x
float64 y
float64 z
";
pub(super) const TWIST_DEF: &str = "\
Vector3  linear
Vector3  angular
";

/// geometry_msgs/Vector3.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// geometry_msgs/Twist (a mobile base's velocity command).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}
impl RosMessage for Twist {
    const PACKAGE: &'static str = "geometry_msgs";
    const NAME: &'static str = "Twist";
    const DEFINITION: &'static str = TWIST_DEF;
    const FIELDS: &'static [(&'static str, &'static str)] = &[
        ("geometry_msgs/Vector3", "linear"),
        ("geometry_msgs/Vector3", "angular"),
    ];
    const DEPENDENCIES: &'static [&'static str] = &["geometry_msgs/Vector3"];
}

/// geometry_msgs/TwistStamped.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistStamped {
    pub header: Header,
    pub twist: Twist,
}
impl RosMessage for TwistStamped {
    const PACKAGE: &'static str = "geometry_msgs";
    const NAME: &'static str = "TwistStamped";
    const DEFINITION: &'static str = "\
std_msgs/Header header
Twist twist
";
    const FIELDS: &'static [(&'static str, &'static str)] = &[
        ("std_msgs/Header", "header"),
        ("geometry_msgs/Twist", "twist"),
    ];
    const DEPENDENCIES: &'static [&'static str] = &[
        HEADER_DEPS[0],
        HEADER_DEPS[1],
        "geometry_msgs/Twist",
        "geometry_msgs/Vector3",
    ];
}

/// std_srvs/Trigger's request: empty, so rosidl gives it one placeholder byte.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TriggerRequest {
    pub structure_needs_at_least_one_member: u8,
}
impl ros2_client::Message for TriggerRequest {}

/// std_srvs/Trigger's response.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TriggerResponse {
    pub success: bool,
    #[serde(deserialize_with = "bounded::string")]
    pub message: String,
}
impl ros2_client::Message for TriggerResponse {}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::{decode, encode};

    #[test]
    fn round_trip_through_cdr() {
        let t = TwistStamped {
            header: Header::now("base"),
            twist: Twist {
                linear: Vector3 {
                    x: 0.5,
                    y: 0.0,
                    z: 0.0,
                },
                angular: Vector3 {
                    x: 0.0,
                    y: 0.0,
                    z: -1.25,
                },
            },
        };
        let back: TwistStamped = decode(&encode(&t).unwrap()).unwrap();
        assert_eq!(back, t);
        let b: Bool = decode(&encode(&Bool { data: true }).unwrap()).unwrap();
        assert!(b.data);
        // A Twist is 6 doubles after the 4-byte encapsulation header.
        assert_eq!(encode(&Twist::default()).unwrap().len(), 4 + 48);
    }

    #[test]
    fn an_oversized_trigger_message_is_refused() {
        let r = TriggerResponse {
            success: true,
            message: "m".repeat(crate::msgs::limits::MAX_STRING_BYTES + 1),
        };
        assert!(decode::<TriggerResponse>(&encode(&r).unwrap()).is_err());
    }
}
