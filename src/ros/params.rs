//! Declared ROS 2 parameters: their defaults, the params-file and `-p` overrides, and typed views.
//!
//! A params file has the rcl layout:
//!
//! ```yaml
//! /**/bagger_arbiter:          # or bagger_arbiter, /robot1/bagger_arbiter, /**
//!   ros__parameters:
//!     tau: 0.15
//!     action_low: [-1.0, -1.0]
//! ```
//!
//! Node keys are fully qualified names (a key without a leading `/` gets one, as in rcl), with
//! `*` matching one name token and `**` any number of them. Nested mappings flatten to dotted
//! names. Later sources win; a source naming a parameter the node did not declare is reported and
//! otherwise ignored (rcl does the same for undeclared overrides).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ros2_client::ParameterValue;
use serde_yaml::Value;
use thiserror::Error;

use super::args::ParamSource;

/// Errors in parameter values or files.
#[derive(Debug, Error)]
pub enum ParamError {
    #[error("cannot read params file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("params file {path} is not valid YAML: {source}")]
    Yaml {
        path: PathBuf,
        source: serde_yaml::Error,
    },
    #[error("params file {path}: {what}")]
    Layout { path: PathBuf, what: String },
    #[error("parameter {name}: {what}")]
    Value { name: String, what: String },
}

/// One declared parameter.
#[derive(Debug, Clone)]
pub struct ParamSpec {
    pub name: &'static str,
    pub default: ParameterValue,
    pub description: &'static str,
    /// May be changed through the parameter services while the node runs.
    pub runtime: bool,
}

/// The current values of a node's declared parameters.
#[derive(Debug, Clone, Default)]
pub struct ParamSet {
    values: BTreeMap<String, ParameterValue>,
    /// Overrides that named no declared parameter (name, where from).
    pub ignored: Vec<(String, String)>,
}

impl ParamSet {
    /// The defaults of `specs`, then every source in order.
    pub fn load(
        specs: &[ParamSpec],
        sources: &[ParamSource],
        node_fqn: &str,
    ) -> Result<ParamSet, ParamError> {
        let mut set = ParamSet {
            values: specs
                .iter()
                .map(|s| (s.name.to_owned(), s.default.clone()))
                .collect(),
            ignored: Vec::new(),
        };
        for src in sources {
            match src {
                ParamSource::Override { name, value } => {
                    let yaml: Value =
                        serde_yaml::from_str(value).unwrap_or(Value::String(value.clone()));
                    set.apply(name, &yaml, "-p")?;
                }
                ParamSource::File(path) => {
                    for (name, v) in read_params_file(path, node_fqn)? {
                        set.apply(&name, &v, &path.display().to_string())?;
                    }
                }
            }
        }
        Ok(set)
    }

    fn apply(&mut self, name: &str, yaml: &Value, origin: &str) -> Result<(), ParamError> {
        let Some(current) = self.values.get(name) else {
            self.ignored.push((name.to_owned(), origin.to_owned()));
            return Ok(());
        };
        let v = yaml_to_param(yaml).ok_or_else(|| ParamError::Value {
            name: name.to_owned(),
            what: format!("unsupported value {yaml:?} (from {origin})"),
        })?;
        let v = coerce(current, v).map_err(|what| ParamError::Value {
            name: name.to_owned(),
            what: format!("{what} (from {origin})"),
        })?;
        self.values.insert(name.to_owned(), v);
        Ok(())
    }

    pub fn get(&self, name: &str) -> Option<&ParameterValue> {
        self.values.get(name)
    }

    pub fn iter(&self) -> impl Iterator<Item = (&String, &ParameterValue)> {
        self.values.iter()
    }

    /// Sets a value, coerced to the declared type.
    pub fn set(&mut self, name: &str, v: ParameterValue) -> Result<(), ParamError> {
        let current = self.values.get(name).ok_or_else(|| ParamError::Value {
            name: name.to_owned(),
            what: "not declared".into(),
        })?;
        let v = coerce(current, v).map_err(|what| ParamError::Value {
            name: name.to_owned(),
            what,
        })?;
        self.values.insert(name.to_owned(), v);
        Ok(())
    }

    fn missing(name: &str, want: &str) -> ParamError {
        ParamError::Value {
            name: name.to_owned(),
            what: format!("expected {want}"),
        }
    }

    pub fn f64(&self, name: &str) -> Result<f64, ParamError> {
        match self.get(name) {
            Some(ParameterValue::Double(x)) => Ok(*x),
            Some(ParameterValue::Integer(i)) => Ok(*i as f64),
            _ => Err(Self::missing(name, "a double")),
        }
    }

    pub fn i64(&self, name: &str) -> Result<i64, ParamError> {
        match self.get(name) {
            Some(ParameterValue::Integer(i)) => Ok(*i),
            _ => Err(Self::missing(name, "an integer")),
        }
    }

    /// A non-negative integer.
    pub fn usize(&self, name: &str) -> Result<usize, ParamError> {
        let i = self.i64(name)?;
        usize::try_from(i).map_err(|_| Self::missing(name, "a non-negative integer"))
    }

    pub fn bool(&self, name: &str) -> Result<bool, ParamError> {
        match self.get(name) {
            Some(ParameterValue::Boolean(b)) => Ok(*b),
            _ => Err(Self::missing(name, "a bool")),
        }
    }

    pub fn string(&self, name: &str) -> Result<String, ParamError> {
        match self.get(name) {
            Some(ParameterValue::String(s)) => Ok(s.clone()),
            _ => Err(Self::missing(name, "a string")),
        }
    }

    pub fn f64_array(&self, name: &str) -> Result<Vec<f64>, ParamError> {
        match self.get(name) {
            Some(ParameterValue::DoubleArray(v)) => Ok(v.clone()),
            Some(ParameterValue::IntegerArray(v)) => Ok(v.iter().map(|i| *i as f64).collect()),
            _ => Err(Self::missing(name, "an array of doubles")),
        }
    }
}

/// Converts a value to the declared parameter's type where that loses nothing
/// (integer -> double, integer array -> double array, empty array -> any array).
pub fn coerce(declared: &ParameterValue, v: ParameterValue) -> Result<ParameterValue, String> {
    use ParameterValue as P;
    let out = match (declared, v) {
        (P::Double(_), P::Integer(i)) => P::Double(i as f64),
        (P::DoubleArray(_), P::IntegerArray(a)) => {
            P::DoubleArray(a.into_iter().map(|i| i as f64).collect())
        }
        (P::DoubleArray(_), P::StringArray(a)) if a.is_empty() => P::DoubleArray(vec![]),
        (P::IntegerArray(_), P::StringArray(a)) if a.is_empty() => P::IntegerArray(vec![]),
        (P::BooleanArray(_), P::StringArray(a)) if a.is_empty() => P::BooleanArray(vec![]),
        (d, v) if std::mem::discriminant(d) == std::mem::discriminant(&v) => v,
        (d, v) => {
            return Err(format!(
                "type {:?} does not match the declared {:?}",
                v.to_parameter_type(),
                d.to_parameter_type()
            ))
        }
    };
    Ok(out)
}

/// A YAML scalar or homogeneous sequence as a parameter value.
pub fn yaml_to_param(v: &Value) -> Option<ParameterValue> {
    use ParameterValue as P;
    Some(match v {
        Value::Bool(b) => P::Boolean(*b),
        Value::Number(n) if n.is_i64() => P::Integer(n.as_i64()?),
        Value::Number(n) => P::Double(n.as_f64()?),
        Value::String(s) => P::String(s.clone()),
        Value::Sequence(items) => {
            if items.is_empty() {
                P::StringArray(vec![])
            } else if items.iter().all(|x| x.is_bool()) {
                P::BooleanArray(items.iter().filter_map(Value::as_bool).collect())
            } else if items.iter().all(|x| x.is_i64()) {
                P::IntegerArray(items.iter().filter_map(Value::as_i64).collect())
            } else if items.iter().all(|x| x.is_number()) {
                P::DoubleArray(items.iter().filter_map(Value::as_f64).collect())
            } else if items.iter().all(|x| x.is_string()) {
                P::StringArray(
                    items
                        .iter()
                        .filter_map(|x| x.as_str().map(str::to_owned))
                        .collect(),
                )
            } else {
                return None;
            }
        }
        _ => return None,
    })
}

/// Does the params-file node key `pattern` name the node `fqn`?
pub fn node_key_matches(pattern: &str, fqn: &str) -> bool {
    let pattern = if pattern.starts_with('/') {
        pattern.to_owned()
    } else {
        format!("/{pattern}")
    };
    let p: Vec<&str> = pattern.trim_start_matches('/').split('/').collect();
    let n: Vec<&str> = fqn.trim_start_matches('/').split('/').collect();
    fn go(p: &[&str], n: &[&str]) -> bool {
        match p.split_first() {
            None => n.is_empty(),
            Some((&"**", rest)) => (0..=n.len()).any(|k| go(rest, &n[k..])),
            Some((tok, rest)) => match n.split_first() {
                Some((name, nrest)) => token_matches(tok, name) && go(rest, nrest),
                None => false,
            },
        }
    }
    go(&p, &n)
}

/// `*` inside a token matches any run of characters.
fn token_matches(pattern: &str, token: &str) -> bool {
    let parts: Vec<&str> = pattern.split('*').collect();
    if parts.len() == 1 {
        return pattern == token;
    }
    let mut rest = token;
    for (i, part) in parts.iter().enumerate() {
        if i == 0 {
            match rest.strip_prefix(part) {
                Some(r) => rest = r,
                None => return false,
            }
        } else if i == parts.len() - 1 {
            return rest.ends_with(part);
        } else {
            match rest.find(part) {
                Some(at) => rest = &rest[at + part.len()..],
                None => return false,
            }
        }
    }
    true
}

/// The parameters a params file gives node `fqn`, in file order, nested names dotted.
pub fn read_params_file(path: &Path, fqn: &str) -> Result<Vec<(String, Value)>, ParamError> {
    let text = std::fs::read_to_string(path).map_err(|source| ParamError::Read {
        path: path.to_owned(),
        source,
    })?;
    parse_params_yaml(&text, fqn).map_err(|e| match e {
        ParamError::Yaml { source, .. } => ParamError::Yaml {
            path: path.to_owned(),
            source,
        },
        ParamError::Layout { what, .. } => ParamError::Layout {
            path: path.to_owned(),
            what,
        },
        other => other,
    })
}

/// [`read_params_file`] on text.
pub fn parse_params_yaml(text: &str, fqn: &str) -> Result<Vec<(String, Value)>, ParamError> {
    let layout = |what: String| ParamError::Layout {
        path: PathBuf::new(),
        what,
    };
    let doc: Value = serde_yaml::from_str(text).map_err(|source| ParamError::Yaml {
        path: PathBuf::new(),
        source,
    })?;
    let top = match doc {
        Value::Mapping(m) => m,
        Value::Null => return Ok(vec![]),
        _ => {
            return Err(layout(
                "the top level must map node names to ros__parameters".into(),
            ))
        }
    };
    let mut out = Vec::new();
    for (key, body) in top {
        let key = key
            .as_str()
            .ok_or_else(|| layout(format!("node key {key:?} is not a string")))?;
        if !node_key_matches(key, fqn) {
            continue;
        }
        let params = body
            .as_mapping()
            .and_then(|m| m.get("ros__parameters"))
            .ok_or_else(|| layout(format!("{key}: expected a ros__parameters mapping")))?;
        flatten("", params, &mut out);
    }
    Ok(out)
}

fn flatten(prefix: &str, v: &Value, out: &mut Vec<(String, Value)>) {
    match v {
        Value::Mapping(m) => {
            for (k, v) in m {
                let k = match k {
                    Value::String(s) => s.clone(),
                    other => serde_yaml::to_string(other)
                        .map(|s| s.trim().to_owned())
                        .unwrap_or_default(),
                };
                let name = if prefix.is_empty() {
                    k
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&name, v, out);
            }
        }
        other => out.push((prefix.to_owned(), other.clone())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ParameterValue as P;

    fn specs() -> Vec<ParamSpec> {
        vec![
            ParamSpec {
                name: "tau",
                default: P::Double(0.15),
                description: "",
                runtime: true,
            },
            ParamSpec {
                name: "mc_samples",
                default: P::Integer(32),
                description: "",
                runtime: false,
            },
            ParamSpec {
                name: "gate",
                default: P::String("bagger".into()),
                description: "",
                runtime: false,
            },
            ParamSpec {
                name: "action_low",
                default: P::DoubleArray(vec![-1.0]),
                description: "",
                runtime: false,
            },
            ParamSpec {
                name: "record_decisions",
                default: P::Boolean(false),
                description: "",
                runtime: false,
            },
            ParamSpec {
                name: "learner.epochs",
                default: P::Integer(10),
                description: "",
                runtime: false,
            },
        ]
    }

    #[test]
    fn node_keys_match_like_rcl() {
        assert!(node_key_matches("/**", "/robot1/bagger_arbiter"));
        assert!(node_key_matches("bagger_arbiter", "/bagger_arbiter"));
        assert!(!node_key_matches(
            "bagger_arbiter",
            "/robot1/bagger_arbiter"
        ));
        assert!(node_key_matches(
            "/**/bagger_arbiter",
            "/robot1/bagger_arbiter"
        ));
        assert!(node_key_matches("/**/bagger_arbiter", "/bagger_arbiter"));
        assert!(node_key_matches("/*/bagger_*", "/robot1/bagger_arbiter"));
        assert!(!node_key_matches("/*/bagger_*", "/bagger_arbiter"));
        assert!(!node_key_matches(
            "/**/bagger_novice",
            "/robot1/bagger_arbiter"
        ));
    }

    #[test]
    fn file_then_override_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("p.yaml");
        std::fs::write(
            &f,
            "/**:\n  ros__parameters:\n    tau: 0.3\n    unknown_one: 1\n\
             bagger_novice:\n  ros__parameters:\n    tau: 9.0\n\
             /**/bagger_arbiter:\n  ros__parameters:\n    mc_samples: 8\n    action_low: [-2, -1]\n    \
             learner:\n      epochs: 50\n",
        )
        .unwrap();
        let sources = vec![
            ParamSource::Override {
                name: "tau".into(),
                value: "0.1".into(),
            },
            ParamSource::File(f.clone()),
            ParamSource::Override {
                name: "gate".into(),
                value: "dagger".into(),
            },
            ParamSource::Override {
                name: "record_decisions".into(),
                value: "true".into(),
            },
        ];
        let set = ParamSet::load(&specs(), &sources, "/robot1/bagger_arbiter").unwrap();
        assert_eq!(set.f64("tau").unwrap(), 0.3); // the file came after -p tau:=0.1
        assert_eq!(set.usize("mc_samples").unwrap(), 8);
        assert_eq!(set.f64_array("action_low").unwrap(), vec![-2.0, -1.0]);
        assert_eq!(set.string("gate").unwrap(), "dagger");
        assert!(set.bool("record_decisions").unwrap());
        assert_eq!(set.i64("learner.epochs").unwrap(), 50);
        assert_eq!(
            set.ignored,
            vec![("unknown_one".to_owned(), f.display().to_string())]
        );
    }

    #[test]
    fn type_mismatch_is_an_error() {
        let sources = vec![ParamSource::Override {
            name: "mc_samples".into(),
            value: "many".into(),
        }];
        assert!(matches!(
            ParamSet::load(&specs(), &sources, "/bagger_arbiter"),
            Err(ParamError::Value { .. })
        ));
        let bad = "bagger_arbiter:\n  tau: 1\n";
        assert!(matches!(
            parse_params_yaml(bad, "/bagger_arbiter"),
            Err(ParamError::Layout { .. })
        ));
    }
}
