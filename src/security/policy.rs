//! The access policy (config/security_policy.yaml) and the DDS Security XML made from it: one
//! governance document for the domain and one permissions document per enclave, in the form
//! `ros2 security` writes (OMG DDS Security 1.1, SROS2 topic mangling).
//!
//! ```yaml
//! domains: [0]              # optional; default: every ROS domain (0-232)
//! common:                   # granted to every enclave (the graph's own topics)
//!   publish: [/rosout, /parameter_events]
//!   subscribe: [/parameter_events]
//! enclaves:
//!   /bagger_arbiter:
//!     publish: [command]        # topics (ROS names; relative ones resolve against /)
//!     subscribe: [observation]
//!     serve: [/bagger_arbiter/*]  # services it answers (parameter services)
//!     call: []                  # services it calls
//! ```
//! A topic `t` is the DDS topic `rt/t`; a service `s` is `rq/sRequest` and `rr/sReply` (the
//! caller publishes requests and subscribes to replies, the server the other way round).
//! `*` and `?` match as in DDS permissions (fnmatch). Every enclave also publishes and
//! subscribes to `ros_discovery_info` (the ROS graph). Everything else is denied.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

use super::SecurityError;

/// What one enclave may do.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Grant {
    #[serde(default)]
    pub publish: Vec<String>,
    #[serde(default)]
    pub subscribe: Vec<String>,
    #[serde(default)]
    pub serve: Vec<String>,
    #[serde(default)]
    pub call: Vec<String>,
}

/// The policy file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Policy {
    #[serde(default)]
    pub domains: Option<Vec<u16>>,
    #[serde(default)]
    pub common: Grant,
    pub enclaves: BTreeMap<String, Grant>,
    /// Topics left open to participants without DDS Security (the rclpy peers of a mixed
    /// graph): the governance then allows unauthenticated participants, and these topics
    /// (plus `ros_discovery_info`) are neither access controlled nor protected. Empty (the
    /// default): every participant must authenticate, every topic is protected.
    #[serde(default)]
    pub open_topics: Vec<String>,
}

/// A fully qualified ROS name or glob: absolute, `[A-Za-z0-9_/*?]`.
fn absolute(name: &str) -> Result<String, String> {
    let full = if name.starts_with('/') {
        name.to_owned()
    } else {
        format!("/{name}")
    };
    let ok = full.len() > 1
        && !full.contains("//")
        && !full.ends_with('/')
        && full[1..]
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '/' | '*' | '?'));
    if ok {
        Ok(full)
    } else {
        Err(format!("{name:?} is not a ROS name"))
    }
}

impl Policy {
    pub fn load(path: &Path) -> Result<Policy, SecurityError> {
        let text = std::fs::read_to_string(path).map_err(|e| SecurityError::io(path, e))?;
        Policy::parse(&text).map_err(|what| SecurityError::Policy {
            path: path.to_owned(),
            what,
        })
    }

    pub fn parse(text: &str) -> Result<Policy, String> {
        let p: Policy = serde_yaml::from_str(text).map_err(|e| e.to_string())?;
        for (enclave, g) in std::iter::once(("common", &p.common))
            .chain(p.enclaves.iter().map(|(k, v)| (k.as_str(), v)))
        {
            if enclave != "common" && !enclave.starts_with('/') {
                return Err(format!("enclave {enclave:?}: enclave names are absolute"));
            }
            for n in g
                .publish
                .iter()
                .chain(&g.subscribe)
                .chain(&g.serve)
                .chain(&g.call)
            {
                absolute(n).map_err(|e| format!("{enclave}: {e}"))?;
            }
        }
        for n in &p.open_topics {
            absolute(n).map_err(|e| format!("open_topics: {e}"))?;
        }
        if let Some(d) = &p.domains {
            if d.is_empty() || d.iter().any(|&d| d > 232) {
                return Err(format!("domains {d:?}: one or more of 0..=232"));
            }
        }
        Ok(p)
    }

    /// The DDS topics `enclave` may publish and subscribe (its grant and the common one).
    /// `None`: the policy does not name the enclave.
    pub fn dds_topics(&self, enclave: &str) -> Option<(Vec<String>, Vec<String>)> {
        let g = self.enclaves.get(enclave)?;
        let mut publish = vec!["ros_discovery_info".to_owned()];
        let mut subscribe = vec!["ros_discovery_info".to_owned()];
        // Names were checked in `parse`.
        let rt = |n: &String| absolute(n).map(|a| format!("rt{a}")).unwrap_or_default();
        let rq = |n: &String| {
            absolute(n)
                .map(|a| format!("rq{a}Request"))
                .unwrap_or_default()
        };
        let rr = |n: &String| {
            absolute(n)
                .map(|a| format!("rr{a}Reply"))
                .unwrap_or_default()
        };
        for g in [&self.common, g] {
            publish.extend(g.publish.iter().map(rt));
            subscribe.extend(g.subscribe.iter().map(rt));
            publish.extend(g.serve.iter().map(rr));
            subscribe.extend(g.serve.iter().map(rq));
            publish.extend(g.call.iter().map(rq));
            subscribe.extend(g.call.iter().map(rr));
        }
        for v in [&mut publish, &mut subscribe] {
            v.sort();
            v.dedup();
        }
        Some((publish, subscribe))
    }

    fn domains_xml(&self, indent: &str) -> String {
        match &self.domains {
            None => format!(
                "{indent}<domains>\n{indent}  <id_range><min>0</min><max>232</max></id_range>\n{indent}</domains>\n"
            ),
            Some(ids) => {
                let mut s = format!("{indent}<domains>\n");
                for id in ids {
                    s.push_str(&format!("{indent}  <id>{id}</id>\n"));
                }
                s.push_str(&format!("{indent}</domains>\n"));
                s
            }
        }
    }

    /// The governance document. Without `open_topics`: authenticated participants only,
    /// access control on join and on every topic, discovery and data encrypted, messages
    /// signed (SROS2's defaults). With them: [`Policy::mixed_governance_xml`].
    pub fn governance_xml(&self) -> String {
        if !self.open_topics.is_empty() {
            return self.mixed_governance_xml();
        }
        format!(
            r#"<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-Security/20170801/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
{domains}      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>SIGN</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>ENCRYPT</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
"#,
            domains = self.domains_xml("      ")
        )
    }

    /// A governance for a graph with peers that cannot authenticate: they may join, and talk
    /// on the open topics (listed first: the first matching rule applies); every other topic
    /// (the rest of `*`: the novice's topics, every service, so the parameter services too)
    /// keeps access control, discovery protection and encryption.
    pub fn mixed_governance_xml(&self) -> String {
        let mut open: Vec<String> = vec!["ros_discovery_info".to_owned()];
        open.extend(
            self.open_topics
                .iter()
                .filter_map(|n| absolute(n).ok().map(|a| format!("rt{a}"))),
        );
        let mut rules = String::new();
        for t in &open {
            rules.push_str(&format!(
                r#"        <topic_rule>
          <topic_expression>{}</topic_expression>
          <enable_discovery_protection>false</enable_discovery_protection>
          <enable_liveliness_protection>false</enable_liveliness_protection>
          <enable_read_access_control>false</enable_read_access_control>
          <enable_write_access_control>false</enable_write_access_control>
          <metadata_protection_kind>NONE</metadata_protection_kind>
          <data_protection_kind>NONE</data_protection_kind>
        </topic_rule>
"#,
                xml_escape(t)
            ));
        }
        format!(
            r#"<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-Security/20170801/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
{domains}      <allow_unauthenticated_participants>true</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>NONE</discovery_protection_kind>
      <liveliness_protection_kind>NONE</liveliness_protection_kind>
      <rtps_protection_kind>NONE</rtps_protection_kind>
      <topic_access_rules>
{rules}        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>ENCRYPT</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
"#,
            domains = self.domains_xml("      ")
        )
    }

    /// The permissions document of `enclave` for the certificate subject `CN=<enclave>`,
    /// valid from `not_before` to `not_after` (`YYYY-MM-DDThh:mm:ss`). `None`: not in the policy.
    pub fn permissions_xml(
        &self,
        enclave: &str,
        not_before: &str,
        not_after: &str,
    ) -> Option<String> {
        let (publish, subscribe) = self.dds_topics(enclave)?;
        let topics = |ts: &[String]| {
            ts.iter()
                .map(|t| format!("            <topic>{}</topic>\n", xml_escape(t)))
                .collect::<String>()
        };
        let name = xml_escape(enclave);
        Some(format!(
            r#"<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-Security/20170801/omg_shared_ca_permissions.xsd">
  <permissions>
    <grant name="{name}">
      <subject_name>CN={name}</subject_name>
      <validity>
        <not_before>{not_before}</not_before>
        <not_after>{not_after}</not_after>
      </validity>
      <allow_rule>
{domains}        <publish>
          <topics>
{pubs}          </topics>
        </publish>
        <subscribe>
          <topics>
{subs}          </topics>
        </subscribe>
      </allow_rule>
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
"#,
            domains = self.domains_xml("        "),
            pubs = topics(&publish),
            subs = topics(&subscribe),
        ))
    }
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> Policy {
        Policy::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/security_policy.yaml"
        )))
        .unwrap()
    }

    /// The enclaves of the shipped policy that may publish `topic` (a DDS name).
    fn publishers(p: &Policy, topic: &str) -> Vec<String> {
        p.enclaves
            .keys()
            .filter(|e| p.dds_topics(e).unwrap().0.iter().any(|t| t == topic))
            .cloned()
            .collect()
    }

    #[test]
    fn the_shipped_policy_is_least_privilege() {
        let p = shipped();
        assert_eq!(publishers(&p, "rt/command"), ["/bagger_arbiter"]);
        assert_eq!(publishers(&p, "rt/expert/command"), ["/bagger_expert"]);
        assert_eq!(publishers(&p, "rt/novice/command"), ["/bagger_novice"]);
        assert_eq!(publishers(&p, "rt/observation"), ["/bagger_sim"]);
        assert_eq!(publishers(&p, "rt/episode"), ["/bagger_sim"]);
        // Only the operator calls the arbiter's parameter services.
        assert_eq!(
            publishers(&p, "rq/bagger_arbiter/*Request"),
            ["/bagger_operator"]
        );
        let (_, arb_sub) = p.dds_topics("/bagger_arbiter").unwrap();
        assert!(arb_sub.contains(&"rt/expert/command".to_owned()));
        assert!(arb_sub.contains(&"rq/bagger_arbiter/*Request".to_owned()));
    }

    #[test]
    fn permissions_name_the_subject_and_deny_the_rest() {
        let p = shipped();
        let x = p
            .permissions_xml(
                "/bagger_expert",
                "2026-01-01T00:00:00",
                "2036-01-01T00:00:00",
            )
            .unwrap();
        assert!(x.contains("<subject_name>CN=/bagger_expert</subject_name>"));
        assert!(x.contains("<topic>rt/expert/command</topic>"));
        assert!(!x.contains("<topic>rt/command</topic>"));
        assert!(x.contains("<default>DENY</default>"));
        assert!(p.permissions_xml("/nobody", "a", "b").is_none());
        assert!(p
            .governance_xml()
            .contains("<allow_unauthenticated_participants>false"));
    }

    #[test]
    fn bad_policies_are_refused_with_the_reason() {
        assert!(Policy::parse("enclaves: {arb: {}}")
            .unwrap_err()
            .contains("absolute"));
        assert!(Policy::parse("enclaves: {/a: {publish: ['bad name']}}")
            .unwrap_err()
            .contains("not a ROS name"));
        assert!(Policy::parse("enclaves: {/a: {publsh: [x]}}")
            .unwrap_err()
            .contains("unknown field"));
        assert!(Policy::parse("domains: [300]\nenclaves: {}")
            .unwrap_err()
            .contains("0..=232"));
    }
}
