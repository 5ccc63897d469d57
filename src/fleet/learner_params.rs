//! `bagger learner`'s parameters: the task's arbiter parameters (`obs_dim`, bounds, predictor,
//! learner settings, `k_mode`, `seed`, `mode`, `record_dir`: [`crate::ros::arbiter_params`]'s
//! specs and [`Settings`]) plus its own, `robots` and `retrain_period_ms`.
//!
//! A params file's section for the arbiter (`/**/bagger_arbiter`, as in `config/*.yaml`) is
//! read first, then the learner's own section (`/**/bagger_learner`), then `-p` overrides: the
//! task file the robots use configures the learner too.

use std::time::Duration;

use ros2_client::ParameterValue;

use crate::ros::arbiter_params::{self, Settings};
use crate::ros::args::{NodeIdentity, ParamSource, RosArgs};
use crate::ros::params::{
    read_params_file, yaml_to_param, Constraint, ParamError, ParamSet, ParamSpec, Range,
};
use crate::ros::RosError;

/// The learner's default node name.
pub const NODE_NAME: &str = "bagger_learner";

/// The learner's own parameters (besides the arbiter's).
pub fn own_specs() -> Vec<ParamSpec> {
    vec![
        ParamSpec {
            name: "robots",
            default: ParameterValue::Integer(1),
            description: "robots in the fleet: a lockstep round waits for this many",
            runtime: false,
            constraint: Constraint::num(Range::closed(1.0, 100_000.0)),
        },
        ParamSpec {
            name: "retrain_period_ms",
            default: ParameterValue::Double(1000.0),
            description: "mode realtime: the least time between two retrains",
            runtime: false,
            constraint: Constraint::Number {
                range: Range::closed(0.0, arbiter_params::MAX_MS),
                unit: "ms",
            },
        },
    ]
}

/// Every parameter the learner declares: the arbiter's, then its own.
pub fn param_specs() -> Vec<ParamSpec> {
    let mut s = arbiter_params::param_specs();
    s.extend(own_specs());
    s
}

/// The learner's typed settings.
#[derive(Debug, Clone)]
pub struct LearnerSettings {
    /// The task's arbiter settings (dimensions, learner, k mode, seed, mode, record_dir).
    pub task: Settings,
    pub robots: usize,
    pub retrain_period: Duration,
}

impl LearnerSettings {
    pub fn from_params(p: &ParamSet) -> Result<LearnerSettings, RosError> {
        let task = Settings::from_params(p)?;
        let ms = p.f64("retrain_period_ms")?;
        let retrain_period = Duration::try_from_secs_f64(ms / 1e3).map_err(|e| {
            RosError::Params(ParamError::Value {
                name: "retrain_period_ms".into(),
                what: e.to_string(),
            })
        })?;
        Ok(LearnerSettings {
            task,
            robots: p.usize("robots")?,
            retrain_period,
        })
    }
}

/// The parameters `bagger learner` would start with `argv` (its `--ros-args`), read and
/// checked; no DDS.
pub fn load_settings<S: AsRef<str>>(argv: &[S]) -> Result<(ParamSet, LearnerSettings), RosError> {
    let (ros, _) = RosArgs::parse(argv)?;
    let id = NodeIdentity::new(&ros, NODE_NAME);
    load_sources(&ros.params, &id)
}

/// [`load_settings`] on parsed sources for the node `id`.
pub fn load_sources(
    sources: &[ParamSource],
    id: &NodeIdentity,
) -> Result<(ParamSet, LearnerSettings), RosError> {
    let fqn = id.fully_qualified_name();
    let arbiter_fqn = NodeIdentity {
        namespace: id.namespace.clone(),
        name: crate::ros::arbiter_node::NODE_NAME.to_owned(),
        enclave: None,
    }
    .fully_qualified_name();
    let mut p = ParamSet::load(&param_specs(), &[], &fqn)?;
    for src in sources {
        match src {
            ParamSource::File(path) => {
                let origin = path.display().to_string();
                for section in [&arbiter_fqn, &fqn] {
                    for (name, v) in read_params_file(path, section)? {
                        apply(&mut p, &name, &v, &origin)?;
                    }
                }
            }
            ParamSource::Override { name, value } => {
                let yaml: serde_yaml::Value =
                    serde_yaml::from_str(value).unwrap_or(serde_yaml::Value::String(value.clone()));
                apply(&mut p, name, &yaml, "-p")?;
            }
        }
    }
    let s = LearnerSettings::from_params(&p)?;
    Ok((p, s))
}

fn apply(
    p: &mut ParamSet,
    name: &str,
    v: &serde_yaml::Value,
    origin: &str,
) -> Result<(), RosError> {
    if p.get(name).is_none() {
        p.ignored.push((name.to_owned(), origin.to_owned()));
        return Ok(());
    }
    let value = yaml_to_param(v).ok_or_else(|| ParamError::Value {
        name: name.to_owned(),
        what: format!("unsupported value (from {origin})"),
    })?;
    p.set(name, value).map_err(|e| match e {
        ParamError::Value { name, what } => RosError::Params(ParamError::Value {
            name,
            what: format!("{what} (from {origin})"),
        }),
        other => RosError::Params(other),
    })
}

/// `bagger learner --help`'s parameter list: its own parameters, then the arbiter's it reads.
pub fn help_text() -> String {
    format!(
        "Parameters of bagger learner (-p NAME:=VALUE):\n{}\nand the task's arbiter parameters (from the params file's bagger_arbiter section), of which it uses obs_dim, act_dim, action_low/high, predictor and learner settings, k_mode, seed, mode, min_samples, record_dir:\n{}",
        crate::ros::params::help_text(&own_specs()),
        crate::ros::params::help_text(&arbiter_params::param_specs())
    )
}
