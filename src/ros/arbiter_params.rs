//! The arbiter's declared parameters and the typed, checked [`Settings`] made from them.
//!
//! [`param_specs`] is the one list: name, type, default, allowed values and one line of doc
//! for each. It feeds the checks of every value (`-p`, `--params-file`, and, for the run-time
//! ones `tau` and `k`, the parameter services through [`check_runtime`]), the parameter list
//! of `bagger arbiter --help`, and the table in README.md's "Parameters" section (a test keeps
//! the two identical). Checks between parameters (bounds against `act_dim`, `low < high`,
//! `safe_command`) are in [`Settings::from_params`]; every error names the parameter(s).

use std::path::PathBuf;
use std::time::Duration;

use ros2_client::ParameterValue;

use super::args::{NodeIdentity, ParamSource, RosArgs};
use super::params::{type_name, value_text, Constraint, ParamError, ParamSet, ParamSpec, Range};
use super::RosError;
use crate::arbiter::validate::Bounds;
use crate::arbiter::{ArbiterConfig, DeferredAction, ExpertMode, Fallback, Mode};
use crate::core::gate::{build_gate, GateConfig};
use crate::core::kmode::KMode;
use crate::core::learner::LearnerConfig;

/// The longest duration parameter: one hour, in ms.
pub const MAX_MS: f64 = 3_600_000.0;
/// The largest dimension (observation, command) and array length.
pub const MAX_DIM: f64 = 65_536.0;
/// The largest `k`: a UCB 100 sigmas out is already "the expert always acts".
pub const MAX_K: f64 = 100.0;
/// The largest `tau` and `tau_safe` (error bounds; the tasks use 0.15 and 0.5).
pub const MAX_TAU: f64 = 1e6;

/// The arbiter's declared parameters.
pub fn param_specs() -> Vec<ParamSpec> {
    use ParameterValue as P;
    let loop_gp = crate::core::predictor::GpConfig::in_loop();
    let s = |name, default, constraint, description| ParamSpec {
        name,
        default,
        description,
        runtime: false,
        constraint,
    };
    let num = |r: Range| Constraint::num(r);
    let ms = |r: Range| Constraint::Number {
        range: r,
        unit: "ms",
    };
    let count = |min: f64, max: f64| Constraint::num(Range::closed(min, max));
    let one_of = Constraint::OneOf;
    let bounds = Constraint::Array {
        min_len: 1,
        max_len: MAX_DIM as usize,
        elem: Range::finite(),
    };
    let timeout = Range::above(0.0, MAX_MS);
    let mut specs = vec![
        ParamSpec {
            runtime: true,
            ..s(
                "tau",
                P::Double(0.15),
                num(Range::above(0.0, MAX_TAU)),
                "bound on mu + k sigma for the novice to act",
            )
        },
        ParamSpec {
            runtime: true,
            ..s(
                "k",
                P::Double(2.0),
                num(Range::closed(0.0, MAX_K)),
                "sigmas in the upper confidence bound (the fixed k)",
            )
        },
        s(
            "k_mode",
            P::String("fixed".into()),
            one_of(&["fixed", "calibrated"]),
            "k as given, or the split-conformal k after each retrain",
        ),
        s(
            "target_miss_rate",
            P::Double(0.05),
            num(Range::open(0.0, 1.0)),
            "calibrated k_mode: the miss rate k is calibrated for",
        ),
        s(
            "calibration_fraction",
            P::Double(0.2),
            num(Range::open(0.0, 1.0)),
            "calibrated k_mode: share of D held out (not trained on) to calibrate k",
        ),
        s(
            "mc_samples",
            P::Integer(32),
            count(2.0, 10_000.0),
            "MC-dropout passes per decision (M)",
        ),
        s(
            "gate",
            P::String("bagger".into()),
            one_of(&[
                "bagger",
                "dagger",
                "safedagger",
                "safe_dagger",
                "expert",
                "expert_only",
                "novice",
                "novice_only",
            ]),
            "who decides who acts",
        ),
        s(
            "predictor",
            P::String("mc_dropout".into()),
            one_of(&["mc_dropout", "gp", "ensemble"]),
            "the error predictor psi",
        ),
        s(
            "mode",
            P::String("lockstep".into()),
            one_of(&["lockstep", "realtime", "real_time"]),
            "lockstep: the sim waits for the arbiter after each episode; realtime: nothing waits",
        ),
        s(
            "novice",
            P::String("topic".into()),
            one_of(&["topic", "in_process"]),
            "topic: the novice's commands come on novice/command; in_process: the arbiter runs its own novice policy on each observation (no DDS hop; no bagger novice needed)",
        ),
        s(
            "novice_timeout_ms",
            P::Double(20.0),
            ms(timeout),
            "wait for the novice after an observation",
        ),
        s(
            "expert_timeout_ms",
            P::Double(500.0),
            ms(timeout),
            "wait for the expert after an observation",
        ),
        s(
            "expert_mode",
            P::String("stream".into()),
            one_of(&["stream", "on_demand"]),
            "stream: the expert answers every observation; on_demand: it is asked (expert/request) only where the gate needs it",
        ),
        // MERGE NOTE: fleet-learner declares the same `robot_name` in src/fleet/client.rs
        // (FleetConfig::robot_name, robot_name_of): keep theirs, drop this spec, the Settings
        // field and arbiter_params::robot_name; ArbiterNode::new resolves the name once.
        s(
            "robot_name",
            P::String(String::new()),
            Constraint::Any,
            "the robot's name in a fleet (ExpertRequest.robot); empty: the namespace without its leading '/', or the node name at the root",
        ),
        s(
            "deferred_action",
            P::String("safe".into()),
            one_of(&["safe", "novice"]),
            "a step whose expert request the fleet's allocator deferred (no expert free): safe (the fallback) or novice (its command if valid, else the fallback)",
        ),
        s(
            "step_deadline_ms",
            P::Double(15.0),
            ms(timeout),
            "realtime mode: latest a step's command goes out after its observation (one control period less the transit back)",
        ),
        s(
            "step_window",
            P::Integer(1000),
            count(1.0, f64::from(u32::MAX)),
            "an observation more steps than this past its episode's last one is refused as a glitch",
        ),
        s(
            "fallback",
            P::String("zero".into()),
            one_of(&["zero", "hold", "safe_command"]),
            "command without a valid one: zero (zero torque), hold (re-sends the last: not safe under torque control), safe_command",
        ),
        s(
            "safe_command",
            P::DoubleArray(vec![]),
            Constraint::Array {
                min_len: 0,
                max_len: MAX_DIM as usize,
                elem: Range::finite(),
            },
            "fallback safe_command: the command sent (act_dim values inside the bounds); empty: unused",
        ),
        s(
            "action_low",
            P::DoubleArray(vec![-1.0, -1.0]),
            bounds.clone(),
            "lower command bounds (act_dim values, each below action_high's)",
        ),
        s(
            "action_high",
            P::DoubleArray(vec![1.0, 1.0]),
            bounds,
            "upper command bounds (act_dim values)",
        ),
        s(
            "obs_dim",
            P::Integer(10),
            count(1.0, MAX_DIM),
            "observation length",
        ),
        s(
            "act_dim",
            P::Integer(2),
            count(1.0, MAX_DIM),
            "command length",
        ),
        s(
            "seed",
            P::Integer(0),
            count(0.0, 1e18),
            "seed of per-step randomness and training",
        ),
        s(
            "record_dir",
            P::String(String::new()),
            Constraint::Any,
            "bag directory for queries (also --record-dir; empty: no recording)",
        ),
        s(
            "record_decisions",
            P::Boolean(false),
            Constraint::Any,
            "record every Decision too",
        ),
        s(
            "record_inputs",
            P::Boolean(false),
            Constraint::Any,
            "record observation, novice/command and expert/command too (replay of every step)",
        ),
        s(
            "frame_id",
            P::String(String::new()),
            Constraint::Any,
            "frame of published headers (empty: the observation's)",
        ),
        s(
            "allow_runtime_params",
            P::Boolean(true),
            Constraint::Any,
            "false: every run-time set_parameters is refused (tau and k stay as started)",
        ),
        s(
            "pinned_publishers",
            P::String(String::new()),
            Constraint::Any,
            "INPUT=/node,...: each input accepts only that node's writers (empty: off)",
        ),
        s(
            "dagger_beta_schedule",
            P::String("exponential".into()),
            one_of(&["linear", "exponential"]),
            "DAgger: how beta_i falls",
        ),
        s(
            "dagger_beta_p",
            P::Double(0.9),
            num(Range::closed(0.0, 1.0)),
            "DAgger exponential: beta_i = p^i",
        ),
        s(
            "dagger_beta_episodes",
            P::Integer(50),
            count(1.0, 1e9),
            "DAgger linear: episodes to beta 0",
        ),
        s(
            "safe_threshold",
            P::Double(0.5),
            num(Range::closed(0.0, 1.0)),
            "SafeDAgger: P(unsafe) above which the expert acts",
        ),
        s(
            "tau_safe",
            P::Double(0.15),
            num(Range::above(0.0, MAX_TAU)),
            "SafeDAgger: error above which a state is labelled unsafe",
        ),
        s(
            "novice_hidden",
            P::IntegerArray(vec![16, 16]),
            Constraint::Array {
                min_len: 1,
                max_len: 16,
                elem: Range::closed(1.0, 4096.0),
            },
            "hidden widths of the novice MLP",
        ),
        s(
            "min_samples",
            P::Integer(10),
            count(1.0, 1e9),
            "queries needed before the first retrain",
        ),
        s(
            "novelty_std",
            P::Double(0.0),
            num(Range::closed(0.0, MAX_TAU)),
            "novelty prior: error std assumed far from D, added to psi's sigma (0: off, the paper's gate)",
        ),
        s(
            "novelty_length",
            P::Double(1.0),
            num(Range::above(0.0, MAX_TAU)),
            "novelty prior: length scale in standardised state units",
        ),
        s(
            "novelty_widen",
            P::Boolean(false),
            Constraint::Any,
            "novelty prior: once D outgrows its 512 centres, widen the length with the covering radius so that no state of D scores as novel",
        ),
        s(
            "startup_wait_ms",
            P::Double(5000.0),
            ms(Range::closed(0.0, MAX_MS)),
            "wait at start for the expert's publisher to match before announcing arbiter/status (0: do not wait)",
        ),
        s(
            "gp_exact_max",
            P::Integer(loop_gp.exact_max as i64),
            count(0.0, 20_000.0),
            "predictor gp: largest D fitted by the exact GP; above it the sparse GP (0: always sparse)",
        ),
        s(
            "gp_inducing",
            P::Integer(loop_gp.inducing as i64),
            count(1.0, 20_000.0),
            "predictor gp: inducing points of the sparse GP",
        ),
        s(
            "gp_hyper_subset",
            P::Integer(loop_gp.hyper_subset as i64),
            count(2.0, 1e6),
            "predictor gp: random share of D the sparse GP fits its hyperparameters on",
        ),
        s(
            "gp_restarts",
            P::Integer(loop_gp.restarts as i64),
            count(0.0, 100.0),
            "predictor gp: random restarts of the hyperparameter search",
        ),
        s(
            "gp_max_iter",
            P::Integer(loop_gp.max_iter as i64),
            count(1.0, 1e6),
            "predictor gp: L-BFGS iterations of the hyperparameter search",
        ),
        s(
            "oof_folds",
            P::Integer(0),
            count(0.0, 100.0),
            "train psi on K-fold out-of-fold novice errors (0 or 1: in-sample errors, as the paper)",
        ),
    ];
    // The standard interfaces (io: standard; README, "Next to ros2_control").
    specs.extend(super::standard_io::param_specs(true));
    // The fleet (issue 15): learner, robot_name, learner_timeout_ms.
    specs.extend(crate::fleet::client::param_specs());
    specs
}

/// A value error naming `name` (one parameter, or several joined by `, `).
fn bad(name: &str, what: String) -> RosError {
    RosError::Params(ParamError::Value {
        name: name.to_owned(),
        what,
    })
}

/// The parameters of the node `bagger arbiter` would start with `argv` (its `--ros-args`
/// blocks), read and checked: no DDS, no file but the params files. The node's name and
/// namespace (`-r __node:=`, `-r __ns:=`) choose the params files' sections.
pub fn load_settings<S: AsRef<str>>(argv: &[S]) -> Result<(ParamSet, Settings), RosError> {
    let (ros, _) = RosArgs::parse(argv)?;
    let id = NodeIdentity::new(&ros, super::arbiter_node::NODE_NAME);
    load_sources(&ros.params, &id.fully_qualified_name())
}

/// [`load_settings`] on parsed sources for the node `fqn`.
pub fn load_sources(sources: &[ParamSource], fqn: &str) -> Result<(ParamSet, Settings), RosError> {
    let p = ParamSet::load(&param_specs(), sources, fqn)?;
    let s = Settings::from_params(&p)?;
    Ok((p, s))
}

/// The typed, checked parameters.
#[derive(Debug, Clone)]
pub struct Settings {
    pub arbiter: ArbiterConfig,
    pub gate: GateConfig,
    pub learner: LearnerConfig,
    pub k: f64,
    pub k_mode: KMode,
    pub predictor: String,
    pub record_dir: Option<PathBuf>,
    pub record_decisions: bool,
    pub record_inputs: bool,
    pub frame_id: String,
    /// How long to wait for the expert's publisher before announcing the status (zero: not).
    pub startup_wait: Duration,
    /// Streamed expert, or asked on demand (`expert/request`).
    pub expert_mode: ExpertMode,
    /// `novice: in_process`: the arbiter computes the novice's command itself.
    pub novice_in_process: bool,
    /// The `robot_name` parameter as given (empty: see [`robot_name`]).
    pub robot_name: String,
    /// What a step whose expert request was deferred gets.
    pub deferred_action: DeferredAction,
    /// The standard interfaces (`io`, topics, tick, lock); used when `io` is standard.
    pub standard: super::standard_io::StandardConfig,
    /// false: run-time parameter sets are all refused ([`check_runtime_allowed`]).
    pub allow_runtime_params: bool,
    /// `pinned_publishers` entries `input=/node` (checked by `Pinning::parse`).
    pub pinned_publishers: Vec<String>,
    /// `learner: fleet`: the fleet's learner trains (src/fleet/client.rs).
    pub fleet: crate::fleet::client::FleetConfig,
}

/// The `pinned_publishers` entries, each checked.
fn pinned_publishers(p: &ParamSet) -> Result<Vec<String>, RosError> {
    let text = p.string("pinned_publishers")?;
    let entries: Vec<String> = text
        .split(',')
        .map(|e| e.trim().to_owned())
        .filter(|e| !e.is_empty())
        .collect();
    super::pinning::Pinning::parse(&entries).map_err(|e| bad("pinned_publishers", e))?;
    Ok(entries)
}

/// [`check_runtime`], behind `allow_runtime_params`: false refuses every run-time set.
pub fn check_runtime_allowed(allow: bool, name: &str, v: &ParameterValue) -> Result<(), String> {
    if !allow {
        return Err(format!(
            "run-time parameter changes are disabled (allow_runtime_params is false); {name} is not changed"
        ));
    }
    check_runtime(name, v)
}

/// A duration parameter in ms (already range-checked; checked again, never a panic).
fn millis(p: &ParamSet, name: &str) -> Result<Duration, RosError> {
    let v = p.f64(name)?;
    Duration::try_from_secs_f64(v / 1e3).map_err(|e| bad(name, format!("{v} ms: {e}")))
}

impl Settings {
    pub fn from_params(p: &ParamSet) -> Result<Settings, RosError> {
        // Every declared value in its range, whatever built `p`.
        for spec in param_specs() {
            let v = p
                .get(spec.name)
                .ok_or_else(|| bad(spec.name, "not declared".into()))?;
            if std::mem::discriminant(v) != std::mem::discriminant(&spec.default) {
                return Err(bad(
                    spec.name,
                    format!("is of type {}, declared {}", type_name(v), spec.type_name()),
                ));
            }
            spec.check(v)?;
        }
        let obs_dim = p.usize("obs_dim")?;
        let act_dim = p.usize("act_dim")?;
        let low = p.f64_array("action_low")?;
        let high = p.f64_array("action_high")?;
        for (name, b) in [("action_low", &low), ("action_high", &high)] {
            if b.len() != act_dim {
                return Err(bad(
                    name,
                    format!("{} values, act_dim is {act_dim}", b.len()),
                ));
            }
        }
        if let Some(i) =
            (0..act_dim).find(|&i| low[i].partial_cmp(&high[i]) != Some(std::cmp::Ordering::Less))
        {
            return Err(bad(
                "action_low, action_high",
                format!("element {i}: low {} is not below high {}", low[i], high[i]),
            ));
        }
        let bounds = Bounds { low, high };
        let mode_s = p.string("mode")?;
        let mode = Mode::parse(&mode_s)
            .ok_or_else(|| bad("mode", format!("{mode_s:?}: lockstep|realtime")))?;
        let fb_s = p.string("fallback")?;
        let safe_command = p.f64_array("safe_command")?;
        if fb_s == "safe_command" {
            if safe_command.len() != act_dim {
                return Err(bad(
                    "safe_command",
                    format!(
                        "fallback is safe_command: needs act_dim = {act_dim} values, got {}",
                        safe_command.len()
                    ),
                ));
            }
            if let Some(i) =
                (0..act_dim).find(|&i| !(bounds.low[i]..=bounds.high[i]).contains(&safe_command[i]))
            {
                return Err(bad(
                    "safe_command",
                    format!(
                        "element {i} ({}) is outside [action_low, action_high] = [{}, {}]",
                        safe_command[i], bounds.low[i], bounds.high[i]
                    ),
                ));
            }
        } else if !safe_command.is_empty() {
            return Err(bad(
                "safe_command, fallback",
                format!(
                    "safe_command is set but fallback is {fb_s}: set fallback:=safe_command or leave safe_command empty"
                ),
            ));
        }
        let fallback = Fallback::parse(&fb_s, &safe_command)
            .ok_or_else(|| bad("fallback", format!("{fb_s:?}: zero|hold|safe_command")))?;
        let seed = p.usize("seed")? as u64;
        let tau = p.f64("tau")?;
        let k = p.f64("k")?;
        let k_mode = KMode::parse(
            &p.string("k_mode")?,
            p.f64("target_miss_rate")?,
            p.f64("calibration_fraction")?,
        )
        .map_err(|e| bad("k_mode", e.to_string()))?;
        let gate_s = p.string("gate")?;
        let gate = GateConfig {
            gate: gate_s.parse().map_err(|e| bad("gate", format!("{e}")))?,
            tau,
            k,
            seed,
            beta_schedule: p.string("dagger_beta_schedule")?.parse().map_err(
                |e: crate::core::gate::GateError| bad("dagger_beta_schedule", e.to_string()),
            )?,
            beta_episodes: u32::try_from(p.usize("dagger_beta_episodes")?)
                .map_err(|e| bad("dagger_beta_episodes", e.to_string()))?,
            beta_p: p.f64("dagger_beta_p")?,
            safe_threshold: p.f64("safe_threshold")?,
            ..GateConfig::default()
        };
        build_gate(&gate).map_err(|e| bad("gate", e.to_string()))?;
        let predictor = p.string("predictor")?;
        let learner = learner_config(p, &gate, &bounds)?;
        let record_dir = p.string("record_dir")?;
        let step_window = u32::try_from(p.usize("step_window")?)
            .map_err(|e| bad("step_window", e.to_string()))?;
        let step_deadline = millis(p, "step_deadline_ms")?;
        let expert_mode_s = p.string("expert_mode")?;
        let expert_mode = ExpertMode::parse(&expert_mode_s).ok_or_else(|| {
            bad(
                "expert_mode",
                format!("{expert_mode_s:?}: stream|on_demand"),
            )
        })?;
        Ok(Settings {
            arbiter: ArbiterConfig {
                obs_dim,
                bounds,
                novice_timeout: millis(p, "novice_timeout_ms")?,
                expert_timeout: millis(p, "expert_timeout_ms")?,
                fallback,
                mode,
                seed,
                early_buffer: 32,
                step_deadline: (mode == Mode::Realtime).then_some(step_deadline),
                step_window,
            },
            gate,
            learner,
            k,
            k_mode,
            predictor,
            record_dir: (!record_dir.is_empty()).then(|| PathBuf::from(record_dir)),
            record_decisions: p.bool("record_decisions")?,
            record_inputs: p.bool("record_inputs")?,
            frame_id: p.string("frame_id")?,
            startup_wait: millis(p, "startup_wait_ms")?,
            expert_mode,
            novice_in_process: p.string("novice")? == "in_process",
            robot_name: p.string("robot_name")?,
            deferred_action: {
                let v = p.string("deferred_action")?;
                DeferredAction::parse(&v)
                    .ok_or_else(|| bad("deferred_action", format!("{v:?}: safe|novice")))?
            },
            standard: super::standard_io::StandardConfig::from_params(p, obs_dim, act_dim)?,
            allow_runtime_params: p.bool("allow_runtime_params")?,
            pinned_publishers: pinned_publishers(p)?,
            fleet: crate::fleet::client::FleetConfig::from_params(p)?,
        })
    }
}

/// The robot's name in a fleet: `given` (the `robot_name` parameter) when set, else the
/// namespace of the node `fqn` (its fully qualified name) without the leading '/', else (at
/// the root) the node's name.
pub fn robot_name(given: &str, fqn: &str) -> String {
    if !given.is_empty() {
        return given.to_owned();
    }
    let (ns, name) = fqn.rsplit_once('/').unwrap_or(("", fqn));
    match ns.trim_start_matches('/') {
        "" => name.to_owned(),
        ns => ns.to_owned(),
    }
}

fn learner_config(
    p: &ParamSet,
    gate: &GateConfig,
    bounds: &Bounds,
) -> Result<LearnerConfig, RosError> {
    use crate::core::gate::GateKind;
    use crate::core::predictor::{EnsembleConfig, GpConfig, McDropoutConfig, PredictorConfig};
    use crate::core::safety::SafetyConfig;
    let predictor_s = p.string("predictor")?;
    let predictor = match predictor_s.as_str() {
        "mc_dropout" => PredictorConfig::McDropout(McDropoutConfig {
            samples: p.usize("mc_samples")?,
            ..McDropoutConfig::default()
        }),
        "gp" => {
            let gp = GpConfig {
                exact_max: p.usize("gp_exact_max")?,
                inducing: p.usize("gp_inducing")?,
                hyper_subset: p.usize("gp_hyper_subset")?,
                restarts: p.usize("gp_restarts")?,
                max_iter: p.usize("gp_max_iter")?,
                ..GpConfig::in_loop()
            };
            gp.check().map_err(|e| {
                bad(
                    "gp_exact_max, gp_inducing, gp_hyper_subset, gp_restarts, gp_max_iter",
                    e.to_string(),
                )
            })?;
            PredictorConfig::Gp(gp)
        }
        "ensemble" => PredictorConfig::Ensemble(EnsembleConfig::default()),
        other => {
            return Err(bad(
                "predictor",
                format!("{other:?}: mc_dropout|gp|ensemble"),
            ))
        }
    };
    let mut c = LearnerConfig::default();
    let hidden = match p.get("novice_hidden") {
        Some(ParameterValue::IntegerArray(h)) => h.clone(),
        other => {
            return Err(bad(
                "novice_hidden",
                format!(
                    "expected an integer array, got {}",
                    other.map(value_text).unwrap_or_default()
                ),
            ))
        }
    };
    c.novice.hidden = hidden
        .iter()
        .map(|h| usize::try_from(*h).map_err(|e| bad("novice_hidden", e.to_string())))
        .collect::<Result<_, _>>()?;
    // DAgger needs no error predictor; SafeDAgger needs its classifier.
    c.predictor = match gate.gate {
        GateKind::Dagger | GateKind::SafeDagger => None,
        _ => Some(predictor),
    };
    if gate.gate == GateKind::SafeDagger {
        c.safety = Some(SafetyConfig {
            tau_safe: p.f64("tau_safe")?,
            ..SafetyConfig::default()
        });
    }
    c.action_low = Some(bounds.low.clone());
    c.action_high = Some(bounds.high.clone());
    c.min_samples = p.usize("min_samples")?;
    c.oof_folds = p.usize("oof_folds")?;
    c.novelty = crate::core::novelty::NoveltyConfig {
        std: p.f64("novelty_std")?,
        length: p.f64("novelty_length")?,
        widen: p.bool("novelty_widen")?,
        ..Default::default()
    };
    c.novelty
        .check()
        .map_err(|e| bad("novelty_std, novelty_length", e.to_string()))?;
    Ok(c)
}

/// The check of a value set through the parameter services while the node runs: the
/// parameter must be a run-time one (`tau`, `k`; the rest are read-only while running), the
/// value of its declared type (no integer for a double, as rclcpp) and inside its range.
/// `Err` is the reason the service returns.
pub fn check_runtime(name: &str, v: &ParameterValue) -> Result<(), String> {
    let specs = param_specs();
    let Some(spec) = specs.iter().find(|s| s.name == name) else {
        return Err(format!("{name} is not a parameter of bagger arbiter"));
    };
    if !spec.runtime {
        return Err(format!("{name} is read-only while running"));
    }
    if std::mem::discriminant(v) != std::mem::discriminant(&spec.default) {
        return Err(format!(
            "{name} is a {}, got a {} ({})",
            spec.type_name(),
            type_name(v),
            value_text(v)
        ));
    }
    spec.check(v).map_err(|e| e.to_string())
}

/// The parameter list of `bagger arbiter --help`: one entry per spec, the same fields as the
/// README table.
pub fn help_text() -> String {
    super::params::help_text(&param_specs())
}

/// The README's parameter table.
pub fn markdown_table() -> String {
    super::params::markdown_table(&param_specs())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::predictor::PredictorConfig;
    use crate::ros::args::ParamSource;

    fn load(sources: &[ParamSource]) -> Result<(ParamSet, Settings), RosError> {
        let p = ParamSet::load(&param_specs(), sources, "/bagger_arbiter")?;
        let s = Settings::from_params(&p)?;
        Ok((p, s))
    }

    fn config(task: &str) -> ParamSource {
        ParamSource::File(
            PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("config")
                .join(format!("{task}.yaml")),
        )
    }

    #[test]
    fn shipped_configs_load_with_every_key_known() {
        for task in ["reacher", "hopper", "ros2_control_example"] {
            let (p, s) = load(&[config(task)]).unwrap();
            assert!(p.ignored.is_empty(), "{task}: unknown keys {:?}", p.ignored);
            assert!(s.learner.novelty.enabled(), "{task}: novelty prior on");
        }
        let (_, hopper) = load(&[config("hopper")]).unwrap();
        assert_eq!(hopper.arbiter.obs_dim, 11);
        match hopper.learner.predictor {
            Some(PredictorConfig::Gp(gp)) => {
                assert_eq!(
                    (gp.exact_max, gp.inducing, gp.hyper_subset),
                    (300, 256, 300)
                );
                assert_eq!((gp.restarts, gp.max_iter), (0, 100));
            }
            other => panic!("hopper predictor {other:?}"),
        }
    }

    fn set(name: &str, value: &str) -> ParamSource {
        ParamSource::Override {
            name: name.into(),
            value: value.into(),
        }
    }

    /// The one-line error of loading `sources`; it must name `names`.
    fn refused(sources: &[ParamSource], names: &str) -> String {
        let err = match load(sources) {
            Ok((_, s)) => panic!("{sources:?} accepted: {:?}", s.arbiter),
            Err(e) => e.to_string(),
        };
        assert!(
            err.starts_with(&format!("parameter {names}: ")),
            "{sources:?}: {err}"
        );
        assert!(!err.contains('\n'), "{err}");
        err
    }

    #[test]
    fn bad_gp_settings_are_a_clear_error() {
        refused(&[config("hopper"), set("gp_inducing", "0")], "gp_inducing");
        refused(
            &[config("hopper"), set("gp_hyper_subset", "1")],
            "gp_hyper_subset",
        );
    }

    #[test]
    fn the_issues_values_are_refused_naming_the_parameter() {
        for name in ["expert_timeout_ms", "novice_timeout_ms", "startup_wait_ms"] {
            let err = refused(&[set(name, "1e300")], name);
            assert!(err.contains("1e300 is out of range"), "{err}");
        }
        assert_eq!(
            refused(&[set("expert_timeout_ms", "1e300")], "expert_timeout_ms"),
            "parameter expert_timeout_ms: 1e300 is out of range (0, 3600000] ms (from -p)"
        );
        for (name, v) in [
            ("obs_dim", "0"),
            ("act_dim", "0"),
            ("tau", "-1"),
            ("tau", "0.0"),
            ("k", "1e308"),
            ("k", "-1"),
            ("gp_inducing", "0"),
            ("novelty_std", "-1.0"),
            ("expert_timeout_ms", "0"),
            ("step_window", "0"),
            ("step_deadline_ms", "-1"),
            ("mc_samples", "1"),
            ("seed", "-1"),
        ] {
            refused(&[set(name, v)], name);
        }
        // 0 is "do not wait" for startup_wait_ms.
        let (_, s) = load(&[set("startup_wait_ms", "0")]).unwrap();
        assert_eq!(s.startup_wait, Duration::ZERO);
        let (_, s) = load(&[set("expert_timeout_ms", "3600000")]).unwrap();
        assert_eq!(s.arbiter.expert_timeout, Duration::from_secs(3600));
        // low not below high, and bounds of the wrong length.
        let err = refused(
            &[set("action_low", "[-1.0, 1.0]")],
            "action_low, action_high",
        );
        assert!(
            err.contains("element 1: low 1 is not below high 1"),
            "{err}"
        );
        refused(
            &[set("action_low", "[0.5, 2.0]")],
            "action_low, action_high",
        );
        refused(&[set("action_high", "[1.0]")], "action_high");
        refused(&[set("act_dim", "3")], "action_low");
    }

    #[test]
    fn fallback_and_safe_command() {
        let (_, s) = load(&[]).unwrap();
        assert_eq!(s.arbiter.fallback, Fallback::Zero, "the default is zero");
        let (_, s) = load(&[set("fallback", "hold")]).unwrap();
        assert_eq!(s.arbiter.fallback, Fallback::Hold);
        let (_, s) = load(&[
            set("fallback", "safe_command"),
            set("safe_command", "[0.5, -1]"),
        ])
        .unwrap();
        assert_eq!(s.arbiter.fallback, Fallback::Safe(vec![0.5, -1.0]));
        refused(&[set("fallback", "safe_command")], "safe_command");
        refused(
            &[
                set("fallback", "safe_command"),
                set("safe_command", "[0.5]"),
            ],
            "safe_command",
        );
        let err = refused(
            &[
                set("fallback", "safe_command"),
                set("safe_command", "[0.0, 1.5]"),
            ],
            "safe_command",
        );
        assert!(err.contains("element 1 (1.5) is outside"), "{err}");
        refused(
            &[set("safe_command", "[0.0, 0.0]")],
            "safe_command, fallback",
        );
        refused(&[set("fallback", "brake")], "fallback");
    }

    #[test]
    fn expert_mode_defaults_to_stream() {
        let (_, s) = load(&[]).unwrap();
        assert_eq!(s.expert_mode, ExpertMode::Stream);
        let (_, s) = load(&[set("expert_mode", "on_demand")]).unwrap();
        assert_eq!(s.expert_mode, ExpertMode::OnDemand);
        refused(&[set("expert_mode", "sometimes")], "expert_mode");
    }

    #[test]
    fn step_deadline_only_in_realtime_and_step_window() {
        let (_, s) = load(&[]).unwrap();
        assert_eq!(s.arbiter.step_deadline, None);
        assert_eq!(s.arbiter.step_window, 1000);
        let (_, s) = load(&[
            set("mode", "realtime"),
            set("step_deadline_ms", "6"),
            set("step_window", "50"),
        ])
        .unwrap();
        assert_eq!(s.arbiter.step_deadline, Some(Duration::from_millis(6)));
        assert_eq!(s.arbiter.step_window, 50);
        let (_, s) = load(&[config("reacher"), set("mode", "realtime")]).unwrap();
        assert_eq!(s.arbiter.step_deadline, Some(Duration::from_millis(15)));
        let (_, s) = load(&[config("hopper"), set("mode", "realtime")]).unwrap();
        assert_eq!(s.arbiter.step_deadline, Some(Duration::from_millis(6)));
    }

    #[test]
    fn run_time_sets_use_the_spec() {
        use ParameterValue as P;
        assert_eq!(check_runtime("tau", &P::Double(0.3)), Ok(()));
        assert_eq!(check_runtime("k", &P::Double(0.0)), Ok(()));
        assert_eq!(check_runtime("k", &P::Double(MAX_K)), Ok(()));
        for (name, v) in [
            ("tau", P::Double(-1.0)),
            ("tau", P::Double(0.0)),
            ("tau", P::Double(f64::NAN)),
            ("tau", P::Double(f64::INFINITY)),
            ("k", P::Double(1e308)),
            ("k", P::Double(-1.0)),
            ("k", P::Double(f64::NEG_INFINITY)),
            ("tau", P::Integer(1)),
            ("k", P::String("2".into())),
            ("tau", P::DoubleArray(vec![0.1])),
        ] {
            let err = check_runtime(name, &v).unwrap_err();
            assert!(err.contains(name), "{name} {v:?}: {err}");
        }
        assert_eq!(
            check_runtime("tau", &P::Double(-1.0)),
            Err("parameter tau: -1 is out of range (0, 1000000]".into())
        );
        assert_eq!(
            check_runtime("expert_timeout_ms", &P::Double(10.0)),
            Err("expert_timeout_ms is read-only while running".into())
        );
        assert!(check_runtime("nonsense", &P::Double(1.0)).is_err());
        // Exactly the specs marked run time are settable.
        let runtime: Vec<_> = param_specs()
            .into_iter()
            .filter(|s| s.runtime)
            .map(|s| s.name)
            .collect();
        assert_eq!(runtime, ["tau", "k"]);
    }

    #[test]
    fn runtime_params_can_be_locked() {
        use ParameterValue as P;
        assert_eq!(check_runtime_allowed(true, "tau", &P::Double(0.3)), Ok(()));
        let e = check_runtime_allowed(false, "tau", &P::Double(0.3)).unwrap_err();
        assert!(
            e.contains("allow_runtime_params is false") && e.contains("tau"),
            "{e}"
        );
        let (_, s) = load(&[config("reacher"), set("allow_runtime_params", "false")]).unwrap();
        assert!(!s.allow_runtime_params);
        let (_, s) = load(&[
            config("reacher"),
            set(
                "pinned_publishers",
                "expert/command=/expert, observation=/sim_bridge",
            ),
        ])
        .unwrap();
        assert_eq!(
            s.pinned_publishers,
            ["expert/command=/expert", "observation=/sim_bridge"]
        );
        let e = refused(
            &[
                config("reacher"),
                set("pinned_publishers", "expert/command"),
            ],
            "pinned_publishers",
        );
        assert!(e.contains("INPUT=/node_fqn"), "{e}");
    }

    #[test]
    fn specs_are_sound() {
        let specs = param_specs();
        let mut names: Vec<_> = specs.iter().map(|s| s.name).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), specs.len(), "one spec per name");
        for s in &specs {
            s.check(&s.default)
                .unwrap_or_else(|e| panic!("default of {}: {e}", s.name));
            assert!(!s.description.is_empty() && !s.description.contains('\n'));
        }
    }

    #[test]
    fn robot_name_defaults_to_the_namespace() {
        assert_eq!(robot_name("", "/robot_3/bagger_arbiter"), "robot_3");
        assert_eq!(robot_name("", "/bagger_arbiter"), "bagger_arbiter");
        assert_eq!(
            robot_name("", "/site_a/arm_1/bagger_arbiter"),
            "site_a/arm_1"
        );
        assert_eq!(robot_name("arm", "/robot_3/bagger_arbiter"), "arm");
        let (_, s) = load(&[]).unwrap();
        assert_eq!(s.deferred_action, DeferredAction::Safe);
        let (_, s) = load(&[set("deferred_action", "novice")]).unwrap();
        assert_eq!(s.deferred_action, DeferredAction::Novice);
        refused(&[set("deferred_action", "wait")], "deferred_action");
    }

    #[test]
    fn readme_lists_the_parameters_of_the_spec() {
        let readme =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).unwrap();
        let table = markdown_table();
        assert!(
            readme.contains("## Parameters\n") && readme.contains(&table),
            "README.md's Parameters table differs from param_specs(); it should read:\n{table}"
        );
        let help = help_text();
        for s in param_specs() {
            for field in [
                s.name.to_owned(),
                s.default_text(),
                s.constraint.text(),
                s.description.to_owned(),
            ] {
                assert!(
                    help.contains(&field),
                    "--help lacks {field:?} of {}",
                    s.name
                );
                assert!(
                    table.contains(&field.replace('|', "\\|")),
                    "table lacks {field:?}"
                );
            }
        }
    }
}
