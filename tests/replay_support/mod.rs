//! Helpers for the replay tests: real MCAP bags written with the mcap crate's Writer.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::io::Cursor;

use bagger::msgs::{Command, Float64MultiArray, Header, JointState, Observation, RosMessage, Time};
use bagger::replay::bag::{encode_cdr, ros2msg_schema};

/// A bag being built in memory.
pub struct BagBuilder {
    w: mcap::Writer<Cursor<Vec<u8>>>,
    seq: u32,
}

impl BagBuilder {
    pub fn new(opts: mcap::WriteOptions) -> Self {
        BagBuilder {
            w: opts
                .profile("ros2")
                .create(Cursor::new(Vec::new()))
                .unwrap(),
            seq: 0,
        }
    }

    /// Small chunks, so a cut falls after some complete ones.
    pub fn chunked(chunk: u64) -> Self {
        Self::new(mcap::WriteOptions::new().chunk_size(Some(chunk)))
    }

    pub fn unchunked() -> Self {
        Self::new(mcap::WriteOptions::new().use_chunks(false))
    }

    /// A channel of type `M` on `topic` with its ros2msg schema.
    pub fn channel<M: RosMessage>(&mut self, topic: &str) -> u16 {
        let schema = ros2msg_schema::<M>();
        let sid = self
            .w
            .add_schema(&M::type_name(), "ros2msg", schema.as_bytes())
            .unwrap();
        self.w
            .add_channel(sid, topic, "cdr", &BTreeMap::new())
            .unwrap()
    }

    /// A channel with a schema of the given name and text.
    pub fn channel_named(&mut self, topic: &str, type_name: &str, text: &str) -> u16 {
        let sid = self
            .w
            .add_schema(type_name, "ros2msg", text.as_bytes())
            .unwrap();
        self.w
            .add_channel(sid, topic, "cdr", &BTreeMap::new())
            .unwrap()
    }

    /// A channel without a schema (schema id 0).
    pub fn channel_no_schema(&mut self, topic: &str) -> u16 {
        self.w
            .add_channel(0, topic, "cdr", &BTreeMap::new())
            .unwrap()
    }

    pub fn write<M: serde::Serialize>(&mut self, ch: u16, log_time: u64, m: &M) {
        let data = encode_cdr(m).unwrap();
        self.raw(ch, log_time, &data);
    }

    pub fn raw(&mut self, ch: u16, log_time: u64, data: &[u8]) {
        self.seq += 1;
        self.w
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: self.seq,
                    log_time,
                    publish_time: log_time,
                },
                data,
            )
            .unwrap();
    }

    pub fn finish(mut self) -> Vec<u8> {
        self.w.finish().unwrap();
        self.w.into_inner().into_inner()
    }
}

pub const DT_NS: u64 = 20_000_000; // 50 Hz
pub const T0_NS: u64 = 1_700_000_000_000_000_000;

pub fn header(ns: u64) -> Header {
    Header {
        stamp: Time::from_nanos(ns),
        frame_id: String::new(),
    }
}

/// A deterministic state for step k (11-d, Reacher-sized).
pub fn state(e: u32, k: u32) -> Vec<f64> {
    (0..11)
        .map(|i| ((e * 1000 + k) as f64 * 0.37 + i as f64 * 1.3).sin())
        .collect()
}

pub fn expert_action(s: &[f64]) -> Vec<f64> {
    vec![(s[0] - s[3]).tanh(), (s[1] * s[2]).tanh()]
}

pub fn novice_action(s: &[f64]) -> Vec<f64> {
    let a = expert_action(s);
    vec![a[0] + 0.2 * s[5], a[1] - 0.1 * s[6]]
}

/// A bagger-typed bag: `episodes` x `steps` observations, novice and expert commands.
pub fn bagger_bag(episodes: u32, steps: u32, chunk: Option<u64>) -> Vec<u8> {
    let mut b = match chunk {
        Some(c) => BagBuilder::chunked(c),
        None => BagBuilder::unchunked(),
    };
    let obs = b.channel::<Observation>("/observation");
    let nov = b.channel::<Command>("/novice/command");
    let exp = b.channel::<Command>("/expert/command");
    for e in 0..episodes {
        for k in 0..steps {
            let t = T0_NS + (e * steps + k) as u64 * DT_NS;
            let s = state(e, k);
            b.write(
                obs,
                t,
                &Observation {
                    header: header(t),
                    episode: e,
                    step: k,
                    data: s.clone(),
                },
            );
            b.write(
                nov,
                t + 1_000_000,
                &Command {
                    header: header(t),
                    episode: e,
                    step: k,
                    model_version: 1,
                    data: novice_action(&s),
                },
            );
            b.write(
                exp,
                t + 2_000_000,
                &Command {
                    header: header(t),
                    episode: e,
                    step: k,
                    model_version: 0,
                    data: expert_action(&s),
                },
            );
        }
    }
    b.finish()
}

pub fn f64_array(data: Vec<f64>) -> Float64MultiArray {
    Float64MultiArray {
        data,
        ..Default::default()
    }
}

pub fn joint_state(t: u64, pos: Vec<f64>, vel: Vec<f64>) -> JointState {
    JointState {
        header: header(t),
        name: (0..pos.len()).map(|i| format!("j{i}")).collect(),
        position: pos,
        velocity: vel,
        effort: vec![],
    }
}
