//! Publisher pinning (issue 11): each input topic accepts samples only from the writers of the
//! one node permitted to publish it, by the ROS graph (`ros_discovery_info`: participant ->
//! nodes -> writer GIDs). The second line of defence, and the only one that works for peers
//! that cannot do DDS Security (the PyPI rclpy wheels).
//!
//! DDS-free: [`Pinning::on_participant`] takes one participant's `ros_discovery_info`,
//! [`Pinning::check`] one sample's writer GID. A writer not (yet) listed under the permitted
//! node is refused, so a sample that arrives before its writer's graph entry is dropped too.
//! Trust on first use: the first participant that declares a permitted node's name owns it;
//! another participant declaring the same name later is an impostor, counted and never
//! accepted (a restarted legitimate node is refused as well until this node restarts).
//!
//! What it does not stop: a rogue that starts before the permitted node under its name, or
//! that forges `ros_discovery_info` naming its writer under the permitted node's participant
//! (the graph is not authenticated without DDS Security).

use std::collections::{BTreeMap, VecDeque};

use crate::msgs::{DiagnosticStatus, KeyValue};

/// A writer's or participant's GID (the 16 bytes of its DDS GUID).
pub type Gid = [u8; 16];

/// What [`Pinning::verdict`] says about one sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Accept,
    Refuse,
    Pending,
}

/// One input's rule and counts.
#[derive(Debug, Clone, PartialEq)]
struct Rule {
    input: String,
    node: String,
    accepted: u64,
    refused: u64,
}

/// The pinned inputs and what the graph says about their nodes.
#[derive(Debug, Clone, Default)]
pub struct Pinning {
    rules: Vec<Rule>,
    /// Permitted node fqn -> the participant that owns it and its writers.
    owners: BTreeMap<String, (Gid, Vec<Gid>)>,
    /// Participants that declared a pinned node owned by another participant.
    impostors: BTreeMap<Gid, String>,
    /// The newest refusal: input, writer, whose it is (a node name or "unknown").
    last_refused: Option<(String, Gid, String)>,
    /// Refusals since the last [`Pinning::take_new_refusals`].
    new_refusals: u64,
}

/// A GID as hex, for the log and the diagnostics.
fn fmt_gid(g: &Gid) -> String {
    g.iter().map(|b| format!("{b:02x}")).collect()
}

impl Pinning {
    /// Pins each `(input, node fqn)`: `input` is the label [`Pinning::check`] is called with.
    pub fn new<I, S, T>(rules: I) -> Pinning
    where
        I: IntoIterator<Item = (S, T)>,
        S: Into<String>,
        T: Into<String>,
    {
        Pinning {
            rules: rules
                .into_iter()
                .map(|(i, n)| Rule {
                    input: i.into(),
                    node: n.into(),
                    accepted: 0,
                    refused: 0,
                })
                .collect(),
            ..Pinning::default()
        }
    }

    /// Parses `input=/node` entries (the `pinned_publishers` parameter).
    pub fn parse(entries: &[String]) -> Result<Pinning, String> {
        let mut rules = Vec::new();
        for e in entries {
            match e.split_once('=') {
                Some((i, n)) if !i.is_empty() && n.starts_with('/') && n.len() > 1 => {
                    rules.push((i.trim().to_owned(), n.trim().to_owned()))
                }
                _ => return Err(format!("{e:?}: expected INPUT=/node_fqn")),
            }
        }
        Ok(Pinning::new(rules))
    }

    pub fn is_empty(&self) -> bool {
        self.rules.is_empty()
    }

    /// `input` accepts no writer at all (the in-process novice: nobody may publish
    /// `novice/command`); replaces a rule for it. Its samples are refused and counted.
    pub fn deny(&mut self, input: &str) {
        self.rules.retain(|r| r.input != input);
        self.rules.push(Rule {
            input: input.to_owned(),
            node: String::new(),
            accepted: 0,
            refused: 0,
        });
    }

    /// One participant's `ros_discovery_info`: its nodes (fqn, writer GIDs), the whole set.
    pub fn on_participant(&mut self, participant: Gid, nodes: &[(String, Vec<Gid>)]) {
        for (fqn, writers) in nodes {
            if !self.rules.iter().any(|r| &r.node == fqn) {
                continue;
            }
            match self.owners.get_mut(fqn) {
                None => {
                    log::info!(
                        "pinning: {fqn} is participant {} ({} writers)",
                        fmt_gid(&participant),
                        writers.len()
                    );
                    self.owners
                        .insert(fqn.clone(), (participant, writers.clone()));
                }
                Some((owner, w)) if *owner == participant => *w = writers.clone(),
                Some((owner, _)) => {
                    if self.impostors.insert(participant, fqn.clone()).is_none() {
                        log::error!(
                            "pinning: participant {} also declares node {fqn}, which participant {} declared first; its writers are refused",
                            fmt_gid(&participant),
                            fmt_gid(owner)
                        );
                    }
                }
            }
        }
    }

    /// Whether a sample on `input` from `writer` is accepted. Inputs without a rule are.
    /// A sample that is [`Verdict::Pending`] counts as refused here.
    pub fn check(&mut self, input: &str, writer: &Gid) -> bool {
        self.verdict(input, writer) == Verdict::Accept
    }

    /// Accept, refuse, or wait: `Pending` while the graph has not named the permitted node's
    /// participant yet (its `ros_discovery_info` can come after its first samples); the
    /// caller holds the sample and asks again after the next graph update. A writer of the
    /// owning participant (same GUID prefix) is accepted before its entry lists it.
    pub fn verdict(&mut self, input: &str, writer: &Gid) -> Verdict {
        let Some(rule) = self.rules.iter_mut().find(|r| r.input == input) else {
            return Verdict::Accept;
        };
        let ok = if rule.node.is_empty() {
            false
        } else {
            let Some((owner, ws)) = self.owners.get(&rule.node) else {
                return Verdict::Pending;
            };
            ws.contains(writer) || writer[..12] == owner[..12]
        };
        if ok {
            rule.accepted += 1;
            return Verdict::Accept;
        }
        rule.refused += 1;
        self.new_refusals += 1;
        let whose = self
            .owners
            .iter()
            .find(|(_, (_, ws))| ws.contains(writer))
            .map(|(n, _)| n.clone())
            .unwrap_or_else(|| "a writer of no permitted node".to_owned());
        if rule.refused == 1 {
            let only = if rule.node.is_empty() {
                "no node".to_owned()
            } else {
                format!("only {}", rule.node)
            };
            log::error!(
                "pinning: refused a sample on {input} from writer {} ({whose}); {only} may publish it",
                fmt_gid(writer),
            );
        }
        self.last_refused = Some((input.to_owned(), *writer, whose));
        Verdict::Refuse
    }

    /// (input, accepted, refused) per rule.
    pub fn counts(&self) -> Vec<(String, u64, u64)> {
        self.rules
            .iter()
            .map(|r| (r.input.clone(), r.accepted, r.refused))
            .collect()
    }

    pub fn refused_total(&self) -> u64 {
        self.rules.iter().map(|r| r.refused).sum()
    }

    /// The `/diagnostics` status `<fqn>: publisher pinning`: ERROR once anything was refused
    /// (or an impostor seen), with the counts per input; OK otherwise.
    pub fn diagnostic(&self, fqn: &str) -> DiagnosticStatus {
        let refused = self.refused_total();
        let bad = refused > 0 || !self.impostors.is_empty();
        let mut values = Vec::new();
        for r in &self.rules {
            values.push(KeyValue {
                key: format!("{}.permitted", r.input),
                value: if r.node.is_empty() {
                    "(none)".to_owned()
                } else {
                    r.node.clone()
                },
            });
            values.push(KeyValue {
                key: format!("{}.accepted", r.input),
                value: r.accepted.to_string(),
            });
            values.push(KeyValue {
                key: format!("{}.refused", r.input),
                value: r.refused.to_string(),
            });
        }
        values.push(KeyValue {
            key: "impostor_participants".into(),
            value: self.impostors.len().to_string(),
        });
        let message = match &self.last_refused {
            Some((input, w, whose)) if bad => format!(
                "{refused} samples from unpermitted publishers refused; last on {input} from writer {} ({whose})",
                fmt_gid(w)
            ),
            _ if bad => format!(
                "{} participants declare a pinned node name owned by another",
                self.impostors.len()
            ),
            _ => "every input sample came from its permitted node".into(),
        };
        DiagnosticStatus {
            level: if bad {
                DiagnosticStatus::ERROR
            } else {
                DiagnosticStatus::OK
            },
            name: format!("{fqn}: publisher pinning"),
            message,
            hardware_id: fqn.to_owned(),
            values,
        }
    }
}

/// An input sample the arbiter waits to check ([`Verdict::Pending`]).
#[derive(Debug, Clone)]
pub enum Held {
    Episode(crate::msgs::EpisodeEvent),
    Observation(crate::msgs::Observation),
    Expert(crate::msgs::Command),
    Novice(crate::msgs::Command),
}

/// The most samples held while the graph catches up; older ones are dropped first.
pub const MAX_HELD: usize = 256;

impl Held {
    fn input(&self) -> &'static str {
        match self {
            Held::Episode(_) => "episode",
            Held::Observation(_) => "observation",
            Held::Expert(_) => "expert/command",
            Held::Novice(_) => "novice/command",
        }
    }
}

/// [`Pinning`] for the arbiter's inputs, with the samples that wait for the graph: what the
/// DDS loop calls per sample and per `ros_discovery_info` entry. Inputs pass untouched when
/// nothing is pinned.
#[derive(Debug, Default)]
pub struct PinnedInputs {
    pin: Pinning,
    held: VecDeque<(Held, Gid)>,
    /// Held samples dropped because [`MAX_HELD`] were waiting.
    pub overflowed: u64,
}

impl PinnedInputs {
    pub fn new(pin: Pinning) -> PinnedInputs {
        PinnedInputs {
            pin,
            ..PinnedInputs::default()
        }
    }

    pub fn is_empty(&self) -> bool {
        self.pin.is_empty()
    }

    /// [`Pinning::deny`].
    pub fn deny(&mut self, input: &str) {
        self.pin.deny(input);
    }

    /// One sample from `writer`: `Some` to deliver now; `None` when refused or held.
    pub fn on_sample(&mut self, h: Held, writer: Gid) -> Option<Held> {
        if self.pin.is_empty() {
            return Some(h);
        }
        match self.pin.verdict(h.input(), &writer) {
            Verdict::Accept => Some(h),
            Verdict::Refuse => None,
            Verdict::Pending => {
                if self.held.len() >= MAX_HELD {
                    self.held.pop_front();
                    self.overflowed += 1;
                }
                self.held.push_back((h, writer));
                None
            }
        }
    }

    /// One participant's graph entry; returns the held samples now accepted, in arrival order.
    pub fn on_participant(&mut self, participant: Gid, nodes: &[(String, Vec<Gid>)]) -> Vec<Held> {
        self.pin.on_participant(participant, nodes);
        let mut ready = Vec::new();
        for (h, w) in std::mem::take(&mut self.held) {
            match self.pin.verdict(h.input(), &w) {
                Verdict::Accept => ready.push(h),
                Verdict::Refuse => {}
                Verdict::Pending => self.held.push_back((h, w)),
            }
        }
        ready
    }

    pub fn held(&self) -> usize {
        self.held.len()
    }

    pub fn pinning(&self) -> &Pinning {
        &self.pin
    }

    pub fn diagnostic(&self, fqn: &str) -> DiagnosticStatus {
        self.pin.diagnostic(fqn)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gid(p: u8, e: u8) -> Gid {
        let mut g = [p; 16];
        g[15] = e;
        g
    }

    #[test]
    fn accepts_only_the_permitted_nodes_writers() {
        let mut p = Pinning::parse(&[
            "expert/command=/expert".to_owned(),
            "observation=/sim_bridge".to_owned(),
        ])
        .unwrap();
        let (expert_w, sim_w, rogue_w) = (gid(1, 3), gid(2, 3), gid(9, 3));
        // Before the graph is known, nothing is accepted: the sample waits.
        assert_eq!(p.verdict("expert/command", &expert_w), Verdict::Pending);
        p.on_participant(gid(1, 0xc1), &[("/expert".into(), vec![expert_w])]);
        p.on_participant(gid(2, 0xc1), &[("/sim_bridge".into(), vec![sim_w])]);
        p.on_participant(gid(9, 0xc1), &[("/rogue".into(), vec![rogue_w])]);
        assert!(p.check("expert/command", &expert_w));
        assert!(p.check("observation", &sim_w));
        assert!(!p.check("expert/command", &rogue_w));
        assert!(
            !p.check("expert/command", &sim_w),
            "another permitted node's writer"
        );
        assert!(p.check("decision", &rogue_w), "an unpinned input");
        assert_eq!(
            p.counts(),
            vec![
                ("expert/command".to_owned(), 1, 2),
                ("observation".to_owned(), 1, 0)
            ]
        );
        let d = p.diagnostic("/bagger_arbiter");
        assert_eq!(d.level, DiagnosticStatus::ERROR);
        assert!(d.message.contains("2 samples"), "{}", d.message);
        // A writer of the owning participant not yet listed is accepted.
        assert!(p.check("expert/command", &gid(1, 9)));
        assert!(d.message.contains("/sim_bridge"), "{}", d.message);
    }

    #[test]
    fn the_first_participant_owns_a_node_name() {
        let mut p = Pinning::new([("expert/command", "/expert")]);
        let (w1, w2) = (gid(1, 3), gid(9, 3));
        p.on_participant(gid(1, 0xc1), &[("/expert".into(), vec![w1])]);
        // An impostor declaring the same name is refused and reported.
        p.on_participant(gid(9, 0xc1), &[("/expert".into(), vec![w2])]);
        assert!(p.check("expert/command", &w1));
        assert!(!p.check("expert/command", &w2));
        // The owner's later writers are picked up.
        let w3 = gid(1, 4);
        p.on_participant(gid(1, 0xc1), &[("/expert".into(), vec![w1, w3])]);
        assert!(p.check("expert/command", &w3));
        let d = p.diagnostic("/a");
        assert_eq!(d.level, DiagnosticStatus::ERROR);
        assert!(d
            .values
            .iter()
            .any(|kv| kv.key == "impostor_participants" && kv.value == "1"));
    }

    #[test]
    fn clean_runs_report_ok_and_bad_rules_are_refused() {
        let mut p = Pinning::new([("observation", "/sim")]);
        p.on_participant(gid(2, 1), &[("/sim".into(), vec![gid(2, 3)])]);
        assert!(p.check("observation", &gid(2, 3)));
        assert_eq!(p.diagnostic("/a").level, DiagnosticStatus::OK);
        assert!(Pinning::parse(&["observation".to_owned()]).is_err());
        assert!(Pinning::parse(&["observation=sim".to_owned()]).is_err());
        assert!(Pinning::parse(&[]).unwrap().is_empty());
    }

    #[test]
    fn held_samples_go_out_in_order_once_the_graph_names_their_node() {
        use crate::msgs::Command;
        let cmd = |step| Command {
            step,
            ..Command::default()
        };
        let mut p = PinnedInputs::new(Pinning::new([("expert/command", "/expert")]));
        let (expert_w, rogue_w) = (gid(1, 3), gid(9, 3));
        assert!(p.on_sample(Held::Expert(cmd(0)), expert_w).is_none());
        assert!(p.on_sample(Held::Expert(cmd(1)), rogue_w).is_none());
        assert!(p.on_sample(Held::Expert(cmd(2)), expert_w).is_none());
        assert_eq!(p.held(), 3);
        // An unpinned input passes at once.
        assert!(p
            .on_sample(Held::Observation(Default::default()), rogue_w)
            .is_some());
        let out = p.on_participant(gid(1, 0xc1), &[("/expert".into(), vec![expert_w])]);
        let steps: Vec<u32> = out
            .iter()
            .map(|h| match h {
                Held::Expert(c) => c.step,
                _ => u32::MAX,
            })
            .collect();
        assert_eq!(steps, [0, 2], "the rogue's held sample is refused");
        assert_eq!(p.held(), 0);
        assert_eq!(
            p.pinning().counts(),
            vec![("expert/command".to_owned(), 2, 1)]
        );
    }

    #[test]
    fn a_denied_input_refuses_every_writer() {
        // The in-process novice: nobody may publish novice/command.
        let mut p = PinnedInputs::new(Pinning::new([("expert/command", "/expert")]));
        p.deny("novice/command");
        p.on_participant(gid(3, 0xc1), &[("/bagger_novice".into(), vec![gid(3, 3)])]);
        assert!(p
            .on_sample(Held::Novice(Default::default()), gid(3, 3))
            .is_none());
        assert!(p
            .on_sample(Held::Novice(Default::default()), gid(9, 3))
            .is_none());
        assert_eq!(p.held(), 0, "refused, not held");
        let d = p.diagnostic("/a");
        assert_eq!(d.level, DiagnosticStatus::ERROR);
        assert!(d
            .values
            .iter()
            .any(|kv| kv.key == "novice/command.permitted" && kv.value == "(none)"));
        assert!(d
            .values
            .iter()
            .any(|kv| kv.key == "novice/command.refused" && kv.value == "2"));
    }
}
