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

/// An interval of numbers; every number in it is finite (NaN and +-Inf are never inside).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    pub min: f64,
    pub max: f64,
    pub min_inclusive: bool,
    pub max_inclusive: bool,
}

impl Range {
    /// `[min, max]`.
    pub const fn closed(min: f64, max: f64) -> Range {
        Range {
            min,
            max,
            min_inclusive: true,
            max_inclusive: true,
        }
    }

    /// `(min, max]`.
    pub const fn above(min: f64, max: f64) -> Range {
        Range {
            min,
            max,
            min_inclusive: false,
            max_inclusive: true,
        }
    }

    /// `(min, max)`.
    pub const fn open(min: f64, max: f64) -> Range {
        Range {
            min,
            max,
            min_inclusive: false,
            max_inclusive: false,
        }
    }

    /// Any finite number.
    pub const fn finite() -> Range {
        Range::closed(f64::MIN, f64::MAX)
    }

    pub fn contains(&self, x: f64) -> bool {
        x.is_finite()
            && (if self.min_inclusive {
                x >= self.min
            } else {
                x > self.min
            })
            && (if self.max_inclusive {
                x <= self.max
            } else {
                x < self.max
            })
    }
}

impl std::fmt::Display for Range {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if *self == Range::finite() {
            return write!(f, "finite");
        }
        write!(
            f,
            "{}{}, {}{}",
            if self.min_inclusive { '[' } else { '(' },
            fmt_num(self.min),
            fmt_num(self.max),
            if self.max_inclusive { ']' } else { ')' }
        )
    }
}

/// A number as a person writes it: `1e300`, not 301 digits.
pub fn fmt_num(x: f64) -> String {
    if x.is_finite() && x != 0.0 && !(1e-4..1e12).contains(&x.abs()) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

/// What values a parameter may take (on top of its declared type).
#[derive(Debug, Clone, PartialEq)]
pub enum Constraint {
    /// Any value of the declared type.
    Any,
    /// A double or integer inside `range`, in `unit` (empty: none).
    Number { range: Range, unit: &'static str },
    /// A string, one of these.
    OneOf(&'static [&'static str]),
    /// An array of `min_len..=max_len` numbers, each inside `elem`.
    Array {
        min_len: usize,
        max_len: usize,
        elem: Range,
    },
}

impl Constraint {
    /// A number in `range`, no unit.
    pub const fn num(range: Range) -> Constraint {
        Constraint::Number { range, unit: "" }
    }

    /// Checks a value already of the declared type: `Err` says why not (the value and the range).
    pub fn check(&self, v: &ParameterValue) -> Result<(), String> {
        use ParameterValue as P;
        match (self, v) {
            (Constraint::Any, _) => Ok(()),
            (Constraint::Number { range, unit }, P::Double(_) | P::Integer(_)) => {
                let x = match v {
                    P::Double(x) => *x,
                    P::Integer(i) => *i as f64,
                    _ => f64::NAN,
                };
                if range.contains(x) {
                    Ok(())
                } else {
                    let unit = if unit.is_empty() {
                        String::new()
                    } else {
                        format!(" {unit}")
                    };
                    Err(format!(
                        "{} is out of range {range}{unit}",
                        match v {
                            P::Integer(i) => i.to_string(),
                            _ => fmt_num(x),
                        }
                    ))
                }
            }
            (Constraint::OneOf(names), P::String(s)) => {
                if names.contains(&s.as_str()) {
                    Ok(())
                } else {
                    Err(format!(
                        "{} is not one of {}",
                        clip(&format!("{s:?}")),
                        names.join("|")
                    ))
                }
            }
            (
                Constraint::Array {
                    min_len,
                    max_len,
                    elem,
                },
                P::DoubleArray(_) | P::IntegerArray(_),
            ) => {
                let xs: Vec<f64> = match v {
                    P::DoubleArray(a) => a.clone(),
                    P::IntegerArray(a) => a.iter().map(|i| *i as f64).collect(),
                    _ => vec![],
                };
                if xs.len() < *min_len || xs.len() > *max_len {
                    return Err(format!(
                        "{} elements, allowed {}",
                        xs.len(),
                        len_text(*min_len, *max_len)
                    ));
                }
                match xs.iter().position(|x| !elem.contains(*x)) {
                    Some(i) => Err(format!(
                        "element {i} ({}) is out of range {elem}",
                        fmt_num(xs[i])
                    )),
                    None => Ok(()),
                }
            }
            (c, v) => Err(format!(
                "value of type {:?} does not fit the constraint {c:?}",
                v.to_parameter_type()
            )),
        }
    }

    /// The allowed values in a few words (`--help`, README).
    pub fn text(&self) -> String {
        match self {
            Constraint::Any => "any".into(),
            Constraint::Number { range, unit: "" } => range.to_string(),
            Constraint::Number { range, unit } => format!("{range} {unit}"),
            Constraint::OneOf(names) => names.join(", "),
            Constraint::Array {
                min_len,
                max_len,
                elem,
            } => format!("{}, each {elem}", len_text(*min_len, *max_len)),
        }
    }
}

fn len_text(min: usize, max: usize) -> String {
    if min == max {
        format!("length {min}")
    } else {
        format!("length {min} to {max}")
    }
}

/// One declared parameter.
#[derive(Debug, Clone)]
pub struct ParamSpec {
    pub name: &'static str,
    pub default: ParameterValue,
    /// One line.
    pub description: &'static str,
    /// May be changed through the parameter services while the node runs.
    pub runtime: bool,
    /// The values it may take; checked on every load and set.
    pub constraint: Constraint,
}

impl ParamSpec {
    /// The declared type as ROS 2 names it: `double`, `integer`, `string`, `double[]` ...
    pub fn type_name(&self) -> &'static str {
        type_name(&self.default)
    }

    /// The default as it would be written after `-p name:=`.
    pub fn default_text(&self) -> String {
        value_text(&self.default)
    }

    /// Checks `v`, already of the declared type, against the constraint.
    pub fn check(&self, v: &ParameterValue) -> Result<(), ParamError> {
        self.constraint.check(v).map_err(|what| ParamError::Value {
            name: self.name.to_owned(),
            what,
        })
    }
}

/// The markdown table of `specs` (README.md): name, type, default, allowed values, whether
/// settable at run time, and the one line of doc; the fields are [`help_text`]'s.
pub fn markdown_table(specs: &[ParamSpec]) -> String {
    let cell = |s: &str| s.replace('|', "\\|");
    let mut out = String::from(
        "| name | type | default | allowed | run time | meaning |\n|---|---|---|---|---|---|\n",
    );
    for s in specs {
        out.push_str(&format!(
            "| `{}` | {} | `{}` | {} | {} | {} |\n",
            s.name,
            s.type_name(),
            cell(&s.default_text()),
            cell(&s.constraint.text()),
            if s.runtime { "yes" } else { "" },
            cell(s.description)
        ));
    }
    out
}

/// The parameter list of a node's `--help`: the fields of [`markdown_table`], two lines each.
pub fn help_text(specs: &[ParamSpec]) -> String {
    let mut out =
        String::from("Parameters (after --ros-args: -p NAME:=VALUE, or --params-file FILE):\n");
    for s in specs {
        out.push_str(&format!(
            "  {}: {}, default {}, allowed {}{}\n      {}\n",
            s.name,
            s.type_name(),
            s.default_text(),
            s.constraint.text(),
            if s.runtime {
                ", settable at run time"
            } else {
                ""
            },
            s.description
        ));
    }
    out
}

/// The ROS 2 name of a value's type.
pub fn type_name(v: &ParameterValue) -> &'static str {
    use ParameterValue as P;
    match v {
        P::NotSet => "not set",
        P::Boolean(_) => "bool",
        P::Integer(_) => "integer",
        P::Double(_) => "double",
        P::String(_) => "string",
        P::ByteArray(_) => "byte[]",
        P::BooleanArray(_) => "bool[]",
        P::IntegerArray(_) => "integer[]",
        P::DoubleArray(_) => "double[]",
        P::StringArray(_) => "string[]",
    }
}

/// A value as YAML would write it (`0.15`, `[-1.0, -1.0]`, `""`).
pub fn value_text(v: &ParameterValue) -> String {
    use ParameterValue as P;
    let dbl = |x: f64| {
        let s = fmt_num(x);
        if x.is_finite() && !s.contains(['.', 'e']) {
            format!("{s}.0")
        } else {
            s
        }
    };
    let list = |items: Vec<String>| format!("[{}]", items.join(", "));
    match v {
        P::NotSet => "~".into(),
        P::Boolean(b) => b.to_string(),
        P::Integer(i) => i.to_string(),
        P::Double(x) => dbl(*x),
        P::String(s) => format!("{s:?}"),
        P::ByteArray(a) => list(a.iter().map(|b| b.to_string()).collect()),
        P::BooleanArray(a) => list(a.iter().map(|b| b.to_string()).collect()),
        P::IntegerArray(a) => list(a.iter().map(|b| b.to_string()).collect()),
        P::DoubleArray(a) => list(a.iter().map(|x| dbl(*x)).collect()),
        P::StringArray(a) => list(a.iter().map(|s| format!("{s:?}")).collect()),
    }
}

/// The current values of a node's declared parameters, each checked against its spec.
#[derive(Debug, Clone, Default)]
pub struct ParamSet {
    values: BTreeMap<String, ParameterValue>,
    specs: BTreeMap<String, ParamSpec>,
    /// Overrides that named no declared parameter (name, where from).
    pub ignored: Vec<(String, String)>,
}

impl ParamSet {
    /// The defaults of `specs`, then every source in order; every value is checked against its
    /// spec's constraint (the defaults too).
    pub fn load(
        specs: &[ParamSpec],
        sources: &[ParamSource],
        node_fqn: &str,
    ) -> Result<ParamSet, ParamError> {
        let mut set = ParamSet {
            values: BTreeMap::new(),
            specs: specs
                .iter()
                .map(|s| (s.name.to_owned(), s.clone()))
                .collect(),
            ignored: Vec::new(),
        };
        for s in specs {
            s.check(&s.default)
                .map_err(|e| with_origin(e, "the default"))?;
            set.values.insert(s.name.to_owned(), s.default.clone());
        }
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
        if !self.values.contains_key(name) {
            self.ignored.push((name.to_owned(), origin.to_owned()));
            return Ok(());
        }
        let v = yaml_to_param(yaml).ok_or_else(|| ParamError::Value {
            name: name.to_owned(),
            what: format!("unsupported value {} (from {origin})", yaml_text(yaml)),
        })?;
        self.set(name, v).map_err(|e| with_origin(e, origin))
    }

    /// The spec `name` was declared with.
    pub fn spec(&self, name: &str) -> Option<&ParamSpec> {
        self.specs.get(name)
    }

    pub fn get(&self, name: &str) -> Option<&ParameterValue> {
        self.values.get(name)
    }

    pub fn iter(&self) -> impl Iterator<Item = (&String, &ParameterValue)> {
        self.values.iter()
    }

    /// Sets a value, coerced to the declared type and checked against the spec's constraint.
    pub fn set(&mut self, name: &str, v: ParameterValue) -> Result<(), ParamError> {
        let current = self.values.get(name).ok_or_else(|| ParamError::Value {
            name: name.to_owned(),
            what: "not declared".into(),
        })?;
        let v = coerce(current, v).map_err(|what| ParamError::Value {
            name: name.to_owned(),
            what,
        })?;
        if let Some(spec) = self.specs.get(name) {
            spec.check(&v)?;
        }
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
                "{} is of type {}, declared {}",
                clip(&value_text(&v)),
                type_name(&v),
                type_name(d)
            ))
        }
    };
    Ok(out)
}

/// `e` with `(from ORIGIN)` appended to a value error.
fn with_origin(e: ParamError, origin: &str) -> ParamError {
    match e {
        ParamError::Value { name, what } => ParamError::Value {
            name,
            what: format!("{what} (from {origin})"),
        },
        other => other,
    }
}

/// At most 60 characters of `s` (error messages stay one short line).
fn clip(s: &str) -> String {
    let one_line: String = s
        .chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect();
    if one_line.chars().count() <= 60 {
        one_line
    } else {
        format!("{}...", one_line.chars().take(57).collect::<String>())
    }
}

fn yaml_text(v: &Value) -> String {
    clip(
        serde_yaml::to_string(v)
            .unwrap_or_else(|_| format!("{v:?}"))
            .trim(),
    )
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
                constraint: Constraint::Number {
                    range: Range::above(0.0, 1e6),
                    unit: "",
                },
            },
            ParamSpec {
                name: "mc_samples",
                default: P::Integer(32),
                description: "",
                runtime: false,
                constraint: Constraint::num(Range::closed(2.0, 1e4)),
            },
            ParamSpec {
                name: "gate",
                default: P::String("bagger".into()),
                description: "",
                runtime: false,
                constraint: Constraint::OneOf(&["bagger", "dagger"]),
            },
            ParamSpec {
                name: "action_low",
                default: P::DoubleArray(vec![-1.0]),
                description: "",
                runtime: false,
                constraint: Constraint::Array {
                    min_len: 1,
                    max_len: 8,
                    elem: Range::finite(),
                },
            },
            ParamSpec {
                name: "record_decisions",
                default: P::Boolean(false),
                description: "",
                runtime: false,
                constraint: Constraint::Any,
            },
            ParamSpec {
                name: "learner.epochs",
                default: P::Integer(10),
                description: "",
                runtime: false,
                constraint: Constraint::num(Range::closed(1.0, 1e6)),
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

    fn load_one(name: &str, value: &str) -> Result<ParamSet, ParamError> {
        let sources = vec![ParamSource::Override {
            name: name.into(),
            value: value.into(),
        }];
        ParamSet::load(&specs(), &sources, "/bagger_arbiter")
    }

    fn refusal(name: &str, value: &str) -> String {
        match load_one(name, value) {
            Ok(set) => panic!("{name}:={value} accepted as {:?}", set.get(name)),
            Err(e @ ParamError::Value { .. }) => {
                let text = e.to_string();
                assert!(text.starts_with(&format!("parameter {name}: ")), "{text}");
                assert!(!text.contains('\n'), "one line: {text}");
                text
            }
            Err(e) => panic!("{name}:={value}: not a value error: {e}"),
        }
    }

    #[test]
    fn constraints_refuse_out_of_range_values_naming_the_range() {
        assert_eq!(
            refusal("tau", "-1"),
            "parameter tau: -1 is out of range (0, 1000000] (from -p)"
        );
        assert_eq!(
            refusal("tau", "1e300"),
            "parameter tau: 1e300 is out of range (0, 1000000] (from -p)"
        );
        for v in [".nan", ".inf", "-.inf", "0", "0.0"] {
            refusal("tau", v);
        }
        assert_eq!(
            refusal("mc_samples", "1"),
            "parameter mc_samples: 1 is out of range [2, 10000] (from -p)"
        );
        assert_eq!(
            refusal("gate", "bogus"),
            "parameter gate: \"bogus\" is not one of bagger|dagger (from -p)"
        );
        assert_eq!(
            refusal("action_low", "[]"),
            "parameter action_low: 0 elements, allowed length 1 to 8 (from -p)"
        );
        assert_eq!(
            refusal("action_low", "[0.0, .nan]"),
            "parameter action_low: element 1 (NaN) is out of range finite (from -p)"
        );
        assert_eq!(
            refusal("mc_samples", "1e300"),
            "parameter mc_samples: 1e300 is of type double, declared integer (from -p)"
        );
        refusal("mc_samples", "[1, 2]");
        refusal("action_low", "lots");
        refusal("learner.epochs", "0");
        // Inside the ranges: accepted, integers coerced to doubles.
        let set = load_one("tau", "1").unwrap();
        assert_eq!(set.f64("tau").unwrap(), 1.0);
        let set = load_one("action_low", "[-2, 3]").unwrap();
        assert_eq!(set.f64_array("action_low").unwrap(), vec![-2.0, 3.0]);
        // A set is checked too, and a refused one leaves the value as it was.
        let mut set = load_one("tau", "0.5").unwrap();
        assert!(set.set("tau", ParameterValue::Double(f64::NAN)).is_err());
        assert_eq!(set.f64("tau").unwrap(), 0.5);
        // A default outside its own range is an error, not a silent start.
        let mut bad = specs();
        bad[0].default = P::Double(-1.0);
        assert!(ParamSet::load(&bad, &[], "/bagger_arbiter").is_err());
    }

    #[test]
    fn texts_for_help() {
        assert_eq!(Range::above(0.0, 3.6e6).to_string(), "(0, 3600000]");
        assert_eq!(Range::open(0.0, 1.0).to_string(), "(0, 1)");
        assert_eq!(fmt_num(1e300), "1e300");
        assert_eq!(value_text(&P::DoubleArray(vec![-1.0, 0.5])), "[-1.0, 0.5]");
        assert_eq!(value_text(&P::String(String::new())), "\"\"");
        assert_eq!(specs()[3].type_name(), "double[]");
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
