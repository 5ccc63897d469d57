//! The ROS 2 command line (`--ros-args ... [--]`), parsed the way rcl parses it.
//!
//! ros2-client does not read `--ros-args`; this module does, for the subset a node needs:
//!
//! | form | meaning |
//! |---|---|
//! | `-r __ns:=/robot1`, `--remap __ns:=/robot1` | the node's namespace |
//! | `-r __node:=name` (also `__name:=`) | the node's name |
//! | `-r from:=to`, `-r node:from:=to` | topic remapping (names resolved before matching) |
//! | `-p name:=value`, `--param name:=value` | a parameter override; the value is YAML |
//! | `--params-file FILE` | a parameters YAML file (`node: ros__parameters: ...`) |
//! | `--log-level LEVEL` | log level (`debug`, `info`, `warn`, `error`, `fatal`) |
//! | `--enclave E`, `-e E` | the DDS Security enclave (`crate::security`; used when `ROS_SECURITY_ENABLE=true`) |
//! | `--log-config-file F`, `--disable-rosout-logs`, ... | accepted and ignored |
//!
//! Several `--ros-args` blocks may appear; each ends at `--` or at the end of the line. Parameter
//! sources apply in the order they appear, later ones winning, as in rcl.

use std::path::PathBuf;

use thiserror::Error;

/// Errors in a `--ros-args` block.
#[derive(Debug, Error, PartialEq)]
pub enum ArgsError {
    #[error("{flag} needs a value")]
    MissingValue { flag: String },
    #[error("expected NAME:=VALUE after {flag}, got {got:?}")]
    BadRule { flag: String, got: String },
    #[error("unknown ROS argument {0:?}")]
    Unknown(String),
    #[error("invalid namespace {0:?}: it must be absolute, like /robot1")]
    BadNamespace(String),
    #[error("invalid node name {0:?}: letters, digits and '_' only, not starting with a digit")]
    BadNodeName(String),
    #[error("invalid name {0:?}")]
    BadName(String),
    #[error("invalid enclave {0:?}: it must be absolute, like /bagger_arbiter")]
    BadEnclave(String),
}

/// One source of parameter values, in command-line order.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamSource {
    /// `-p name:=value` (value still YAML text).
    Override { name: String, value: String },
    /// `--params-file FILE`.
    File(PathBuf),
}

/// A remapping rule `[node:]from:=to`.
#[derive(Debug, Clone, PartialEq)]
pub struct Remap {
    /// Only for this node name (`node:from:=to`), or for every node.
    pub node: Option<String>,
    pub from: String,
    pub to: String,
}

/// What the `--ros-args` blocks said.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RosArgs {
    pub namespace: Option<String>,
    pub node_name: Option<String>,
    pub remaps: Vec<Remap>,
    pub params: Vec<ParamSource>,
    pub log_level: Option<String>,
    /// `--enclave` (`-e`): an absolute enclave name, e.g. `/bagger_arbiter`.
    pub enclave: Option<String>,
}

impl RosArgs {
    /// Parses a command line, picking out the `--ros-args` blocks. Arguments outside the blocks
    /// are returned separately (they belong to the program).
    pub fn parse<S: AsRef<str>>(argv: &[S]) -> Result<(RosArgs, Vec<String>), ArgsError> {
        let mut out = RosArgs::default();
        let mut rest = Vec::new();
        let mut in_ros = false;
        let mut i = 0;
        let next = |i: &mut usize, flag: &str| -> Result<String, ArgsError> {
            *i += 1;
            argv.get(*i)
                .map(|s| s.as_ref().to_owned())
                .ok_or_else(|| ArgsError::MissingValue {
                    flag: flag.to_owned(),
                })
        };
        while i < argv.len() {
            let a = argv[i].as_ref();
            if !in_ros {
                if a == "--ros-args" {
                    in_ros = true;
                } else {
                    rest.push(a.to_owned());
                }
                i += 1;
                continue;
            }
            match a {
                "--" => in_ros = false,
                "--ros-args" => {}
                "-r" | "--remap" => {
                    let v = next(&mut i, a)?;
                    out.add_remap(a, &v)?;
                }
                "-p" | "--param" => {
                    let v = next(&mut i, a)?;
                    let (name, value) = split_rule(a, &v)?;
                    out.params.push(ParamSource::Override {
                        name: name.to_owned(),
                        value: value.to_owned(),
                    });
                }
                "--params-file" => {
                    let v = next(&mut i, a)?;
                    out.params.push(ParamSource::File(PathBuf::from(v)));
                }
                "--log-level" => {
                    let v = next(&mut i, a)?;
                    // `--log-level name:=level` sets one logger; bagger has one.
                    let level = v.rsplit(":=").next().unwrap_or(&v).to_owned();
                    out.log_level = Some(level);
                }
                "-e" | "--enclave" => {
                    let v = next(&mut i, a)?;
                    if !v.starts_with('/') {
                        return Err(ArgsError::BadEnclave(v));
                    }
                    out.enclave = Some(v);
                }
                "--log-config-file" => {
                    next(&mut i, a)?;
                }
                "--enable-rosout-logs"
                | "--disable-rosout-logs"
                | "--enable-stdout-logs"
                | "--disable-stdout-logs"
                | "--enable-external-lib-logs"
                | "--disable-external-lib-logs" => {}
                other => return Err(ArgsError::Unknown(other.to_owned())),
            }
            i += 1;
        }
        Ok((out, rest))
    }

    fn add_remap(&mut self, flag: &str, rule: &str) -> Result<(), ArgsError> {
        let (lhs, to) = split_rule(flag, rule)?;
        let (node, from) = match lhs.split_once(':') {
            Some((n, f)) if !n.is_empty() && !n.starts_with('/') => (Some(n.to_owned()), f),
            _ => (None, lhs),
        };
        match from {
            "__ns" => {
                validate_namespace(to)?;
                self.namespace = Some(to.to_owned());
            }
            "__node" | "__name" => {
                validate_node_name(to)?;
                self.node_name = Some(to.to_owned());
            }
            _ => self.remaps.push(Remap {
                node,
                from: from.to_owned(),
                to: to.to_owned(),
            }),
        }
        Ok(())
    }
}

fn split_rule<'a>(flag: &str, rule: &'a str) -> Result<(&'a str, &'a str), ArgsError> {
    match rule.split_once(":=") {
        Some((l, r)) if !l.is_empty() => Ok((l, r)),
        _ => Err(ArgsError::BadRule {
            flag: flag.to_owned(),
            got: rule.to_owned(),
        }),
    }
}

/// Checks a namespace: absolute, tokens of `[A-Za-z0-9_]`, no empty token (except `/`).
pub fn validate_namespace(ns: &str) -> Result<(), ArgsError> {
    let bad = || ArgsError::BadNamespace(ns.to_owned());
    if ns == "/" {
        return Ok(());
    }
    let body = ns.strip_prefix('/').ok_or_else(bad)?;
    for tok in body.split('/') {
        if !valid_token(tok) {
            return Err(bad());
        }
    }
    Ok(())
}

/// Checks a node's base name.
pub fn validate_node_name(name: &str) -> Result<(), ArgsError> {
    if valid_token(name) {
        Ok(())
    } else {
        Err(ArgsError::BadNodeName(name.to_owned()))
    }
}

fn valid_token(tok: &str) -> bool {
    let mut chars = tok.chars();
    match chars.next() {
        Some(c) if c.is_ascii_alphabetic() || c == '_' => {}
        _ => return false,
    }
    chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// A node's identity after `__ns` / `__node`: what names resolve against.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeIdentity {
    pub namespace: String,
    pub name: String,
    /// The DDS Security enclave (`--enclave`); `None`: the default, `/`.
    pub enclave: Option<String>,
}

impl NodeIdentity {
    pub fn new(args: &RosArgs, default_name: &str) -> Self {
        NodeIdentity {
            namespace: args.namespace.clone().unwrap_or_else(|| "/".to_owned()),
            name: args
                .node_name
                .clone()
                .unwrap_or_else(|| default_name.to_owned()),
            enclave: args.enclave.clone(),
        }
    }

    /// `/ns/name`.
    pub fn fully_qualified_name(&self) -> String {
        if self.namespace == "/" {
            format!("/{}", self.name)
        } else {
            format!("{}/{}", self.namespace, self.name)
        }
    }

    /// Expands a topic name to a fully qualified one: absolute names stay, `~/x` is private to
    /// the node, anything else is relative to the namespace.
    pub fn expand(&self, name: &str) -> Result<String, ArgsError> {
        let full = if name.starts_with('/') {
            name.to_owned()
        } else if name == "~" {
            self.fully_qualified_name()
        } else if let Some(rest) = name.strip_prefix("~/") {
            format!("{}/{}", self.fully_qualified_name(), rest)
        } else if self.namespace == "/" {
            format!("/{name}")
        } else {
            format!("{}/{}", self.namespace, name)
        };
        let body = &full[1..];
        if body.is_empty() || !body.split('/').all(valid_token) {
            return Err(ArgsError::BadName(name.to_owned()));
        }
        Ok(full)
    }

    /// The fully qualified name a topic ends up on: expanded, then the first matching remap rule
    /// (rules for this node name or for all nodes; the rule's names are expanded too).
    pub fn resolve(&self, name: &str, remaps: &[Remap]) -> Result<String, ArgsError> {
        let full = self.expand(name)?;
        for r in remaps {
            if let Some(n) = &r.node {
                if n != &self.name {
                    continue;
                }
            }
            if self.expand(&r.from)? == full {
                return self.expand(&r.to);
            }
        }
        Ok(full)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_a_full_block() {
        let argv = [
            "--record-dir",
            "/tmp/x",
            "--ros-args",
            "-r",
            "__ns:=/robot1",
            "-r",
            "__node:=arb2",
            "-r",
            "command:=/robot1/cmd",
            "-p",
            "tau:=0.2",
            "--params-file",
            "config/reacher.yaml",
            "--param",
            "gate:=dagger",
            "--log-level",
            "debug",
            "--enclave",
            "/bagger_arbiter",
            "--",
            "tail",
        ];
        let (a, rest) = RosArgs::parse(&argv).unwrap();
        assert_eq!(rest, vec!["--record-dir", "/tmp/x", "tail"]);
        assert_eq!(a.namespace.as_deref(), Some("/robot1"));
        assert_eq!(a.node_name.as_deref(), Some("arb2"));
        assert_eq!(
            a.remaps,
            vec![Remap {
                node: None,
                from: "command".into(),
                to: "/robot1/cmd".into()
            }]
        );
        assert_eq!(
            a.params,
            vec![
                ParamSource::Override {
                    name: "tau".into(),
                    value: "0.2".into()
                },
                ParamSource::File("config/reacher.yaml".into()),
                ParamSource::Override {
                    name: "gate".into(),
                    value: "dagger".into()
                },
            ]
        );
        assert_eq!(a.log_level.as_deref(), Some("debug"));
        assert_eq!(a.enclave.as_deref(), Some("/bagger_arbiter"));
        assert_eq!(
            NodeIdentity::new(&a, "x").enclave.as_deref(),
            Some("/bagger_arbiter")
        );
        assert_eq!(
            RosArgs::parse(&["--ros-args", "-e", "arb"]).unwrap_err(),
            ArgsError::BadEnclave("arb".into())
        );
    }

    #[test]
    fn rejects_malformed() {
        assert_eq!(
            RosArgs::parse(&["--ros-args", "-p"]).unwrap_err(),
            ArgsError::MissingValue { flag: "-p".into() }
        );
        assert!(matches!(
            RosArgs::parse(&["--ros-args", "-p", "tau=0.2"]).unwrap_err(),
            ArgsError::BadRule { .. }
        ));
        assert!(matches!(
            RosArgs::parse(&["--ros-args", "-r", "__ns:=robot1"]).unwrap_err(),
            ArgsError::BadNamespace(_)
        ));
        assert!(matches!(
            RosArgs::parse(&["--ros-args", "-r", "__node:=9x"]).unwrap_err(),
            ArgsError::BadNodeName(_)
        ));
        assert!(matches!(
            RosArgs::parse(&["--ros-args", "--bogus"]).unwrap_err(),
            ArgsError::Unknown(_)
        ));
    }

    #[test]
    fn resolves_and_remaps_names() {
        let (a, _) = RosArgs::parse(&[
            "--ros-args",
            "-r",
            "__ns:=/robot1",
            "-r",
            "observation:=/sim/obs",
            "-r",
            "other_node:command:=/never",
            "-r",
            "bagger_arbiter:decision:=decisions",
        ])
        .unwrap();
        let id = NodeIdentity::new(&a, "bagger_arbiter");
        assert_eq!(id.fully_qualified_name(), "/robot1/bagger_arbiter");
        assert_eq!(id.resolve("observation", &a.remaps).unwrap(), "/sim/obs");
        assert_eq!(
            id.resolve("/robot1/observation", &a.remaps).unwrap(),
            "/sim/obs"
        );
        assert_eq!(id.resolve("command", &a.remaps).unwrap(), "/robot1/command");
        assert_eq!(
            id.resolve("decision", &a.remaps).unwrap(),
            "/robot1/decisions"
        );
        assert_eq!(
            id.resolve("novice/command", &a.remaps).unwrap(),
            "/robot1/novice/command"
        );
        assert_eq!(
            id.resolve("/diagnostics", &a.remaps).unwrap(),
            "/diagnostics"
        );
        assert_eq!(
            id.resolve("~/status", &a.remaps).unwrap(),
            "/robot1/bagger_arbiter/status"
        );
        assert!(id.resolve("bad//name", &a.remaps).is_err());
        let root = NodeIdentity::new(&RosArgs::default(), "n");
        assert_eq!(root.resolve("observation", &[]).unwrap(), "/observation");
    }
}
