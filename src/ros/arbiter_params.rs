//! The arbiter's declared parameters and the typed, checked [`Settings`] made from them.
//!
//! Declared parameters (all settable by `-p` and `--params-file`; `tau` and `k` also at run
//! time through the parameter services):
//!
//! | name | default | meaning |
//! |---|---|---|
//! | `tau` | 0.15 | BAgger's bound on `mu + k sigma` |
//! | `k` | 2.0 | sigmas in the upper confidence bound (the fixed `k`) |
//! | `k_mode` | fixed | `fixed`: `k` as given; `calibrated`: split-conformal `k` after each retrain ([`crate::arbiter::kmode`]) |
//! | `target_miss_rate` | 0.05 | calibrated mode: the miss rate `k` is calibrated for |
//! | `calibration_fraction` | 0.2 | calibrated mode: share of D held out for calibration (not trained on) |
//! | `mc_samples` | 32 | M, MC-dropout passes per decision |
//! | `gate` | bagger | bagger, dagger, safedagger, expert, novice |
//! | `predictor` | mc_dropout | mc_dropout, gp, ensemble |
//! | `gp_exact_max`, `gp_inducing`, `gp_hyper_subset`, `gp_restarts`, `gp_max_iter` | 300, 256, 300, 0, 100 | predictor gp: exact GP up to `gp_exact_max` samples of D, else sparse with `gp_inducing` points; hyperparameters by L-BFGS on `gp_hyper_subset` samples (about 0.5 s per retrain at 8000 11-D samples) |
//! | `mode` | lockstep | lockstep or realtime |
//! | `tau_safe` | 0.15 | safedagger: error bound of the safety classifier's label |
//! | `novice_hidden` | [16, 16] | hidden widths of the novice MLP |
//! | `min_samples` | 10 | queries needed before the first retrain |
//! | `novelty_std`, `novelty_length` | 0.0, 1.0 | novelty prior ([`crate::core::novelty`]): error std assumed far from D, and its length scale in standardised state units (std 0: the paper's gate) |
//! | `oof_folds` | 0 | psi on K-fold out-of-fold novice errors (0: in-sample, as the paper) |
//! | `novice_timeout_ms` | 20 | wait for the novice after an observation |
//! | `expert_timeout_ms` | 500 | wait for the expert after an observation |
//! | `fallback` | hold | zero or hold |
//! | `startup_wait_ms` | 5000 | at start, wait this long for the expert's publisher to match before the first (latched) `arbiter/status`, which a lockstep sim waits for |
//! | `action_low`, `action_high` | [-1,-1], [1,1] | command bounds |
//! | `obs_dim`, `act_dim` | 10, 2 | lengths of observations and commands |
//! | `seed` | 0 | per-step randomness and training seeds |
//! | `record_dir` | "" | bag directory (also `--record-dir`) |
//! | `record_decisions` | false | record every Decision too |
//! | `record_inputs` | false | record the observation, novice/command and expert/command messages too, so that `bagger replay` reproduces every step (with `record_decisions`, checks every Decision) |
//! | `frame_id` | "" | frame of published headers (empty: the observation's) |

use std::path::PathBuf;
use std::time::Duration;

use ros2_client::ParameterValue;

use super::params::{ParamSet, ParamSpec};
use super::RosError;
use crate::arbiter::kmode::KMode;
use crate::arbiter::validate::Bounds;
use crate::arbiter::{ArbiterConfig, Fallback, Mode};
use crate::core::gate::{build_gate, GateConfig};
use crate::core::learner::LearnerConfig;

/// The arbiter's declared parameters.
pub fn param_specs() -> Vec<ParamSpec> {
    use ParameterValue as P;
    let loop_gp = crate::core::predictor::GpConfig::in_loop();
    let s = |name, default, description, runtime| ParamSpec {
        name,
        default,
        description,
        runtime,
    };
    vec![
        s(
            "tau",
            P::Double(0.15),
            "bound on mu + k sigma for the novice to act",
            true,
        ),
        s(
            "k",
            P::Double(2.0),
            "sigmas in the upper confidence bound",
            true,
        ),
        s(
            "k_mode",
            P::String("fixed".into()),
            "fixed|calibrated: k as given, or split-conformal k after each retrain",
            false,
        ),
        s(
            "target_miss_rate",
            P::Double(0.05),
            "calibrated k_mode: target miss rate",
            false,
        ),
        s(
            "calibration_fraction",
            P::Double(0.2),
            "calibrated k_mode: share of D held out (not trained on) to calibrate k",
            false,
        ),
        s(
            "mc_samples",
            P::Integer(32),
            "MC-dropout passes per decision (M)",
            false,
        ),
        s(
            "gate",
            P::String("bagger".into()),
            "bagger|dagger|safedagger|expert|novice",
            false,
        ),
        s(
            "predictor",
            P::String("mc_dropout".into()),
            "mc_dropout|gp|ensemble",
            false,
        ),
        s(
            "mode",
            P::String("lockstep".into()),
            "lockstep|realtime",
            false,
        ),
        s(
            "novice_timeout_ms",
            P::Double(20.0),
            "wait for the novice after an observation",
            false,
        ),
        s(
            "expert_timeout_ms",
            P::Double(500.0),
            "wait for the expert after an observation",
            false,
        ),
        s("fallback", P::String("hold".into()), "zero|hold", false),
        s(
            "action_low",
            P::DoubleArray(vec![-1.0, -1.0]),
            "lower command bounds",
            false,
        ),
        s(
            "action_high",
            P::DoubleArray(vec![1.0, 1.0]),
            "upper command bounds",
            false,
        ),
        s("obs_dim", P::Integer(10), "observation length", false),
        s("act_dim", P::Integer(2), "command length", false),
        s(
            "seed",
            P::Integer(0),
            "seed of per-step randomness and training",
            false,
        ),
        s(
            "record_dir",
            P::String(String::new()),
            "bag directory for queries",
            false,
        ),
        s(
            "record_decisions",
            P::Boolean(false),
            "record every Decision too",
            false,
        ),
        s(
            "record_inputs",
            P::Boolean(false),
            "record observation, novice/command and expert/command too (replay of every step)",
            false,
        ),
        s(
            "frame_id",
            P::String(String::new()),
            "frame of published headers",
            false,
        ),
        s(
            "dagger_beta_schedule",
            P::String("exponential".into()),
            "linear|exponential",
            false,
        ),
        s(
            "dagger_beta_p",
            P::Double(0.9),
            "DAgger: beta_i = p^i",
            false,
        ),
        s(
            "dagger_beta_episodes",
            P::Integer(50),
            "DAgger linear: episodes to beta 0",
            false,
        ),
        s(
            "safe_threshold",
            P::Double(0.5),
            "SafeDAgger: P(unsafe) above which the expert acts",
            false,
        ),
        s(
            "tau_safe",
            P::Double(0.15),
            "SafeDAgger: error above which a state is labelled unsafe",
            false,
        ),
        s(
            "novice_hidden",
            P::IntegerArray(vec![16, 16]),
            "hidden widths of the novice MLP",
            false,
        ),
        s(
            "min_samples",
            P::Integer(10),
            "queries needed before the first retrain",
            false,
        ),
        s(
            "novelty_std",
            P::Double(0.0),
            "novelty prior: error std assumed far from D, added to psi's sigma (0: off, the paper's gate)",
            false,
        ),
        s(
            "novelty_length",
            P::Double(1.0),
            "novelty prior: length scale in standardised state units",
            false,
        ),
        s(
            "startup_wait_ms",
            P::Double(5000.0),
            "wait at start for the expert's publisher to match before announcing arbiter/status (0: do not wait)",
            false,
        ),
        s(
            "gp_exact_max",
            P::Integer(loop_gp.exact_max as i64),
            "predictor gp: largest D fitted by the exact GP; above it the sparse GP",
            false,
        ),
        s(
            "gp_inducing",
            P::Integer(loop_gp.inducing as i64),
            "predictor gp: inducing points of the sparse GP",
            false,
        ),
        s(
            "gp_hyper_subset",
            P::Integer(loop_gp.hyper_subset as i64),
            "predictor gp: random share of D the sparse GP fits its hyperparameters on",
            false,
        ),
        s(
            "gp_restarts",
            P::Integer(loop_gp.restarts as i64),
            "predictor gp: random restarts of the hyperparameter search",
            false,
        ),
        s(
            "gp_max_iter",
            P::Integer(loop_gp.max_iter as i64),
            "predictor gp: L-BFGS iterations of the hyperparameter search",
            false,
        ),
        s(
            "oof_folds",
            P::Integer(0),
            "train psi on K-fold out-of-fold novice errors (0: in-sample errors, as the paper)",
            false,
        ),
    ]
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
    /// How long to wait for the expert's publisher before announcing the status.
    pub startup_wait: Duration,
}

impl Settings {
    pub fn from_params(p: &ParamSet) -> Result<Settings, RosError> {
        let cfg = |what: String| RosError::Config(what);
        let obs_dim = p.usize("obs_dim")?;
        let act_dim = p.usize("act_dim")?;
        let low = p.f64_array("action_low")?;
        let high = p.f64_array("action_high")?;
        let bounds = Bounds { low, high };
        if bounds.dim() != act_dim || !bounds.is_consistent() {
            return Err(cfg(format!(
                "action_low/action_high must be {act_dim} pairs with low <= high, got {:?} / {:?}",
                bounds.low, bounds.high
            )));
        }
        let ms = |name: &str| -> Result<Duration, RosError> {
            let v = p.f64(name)?;
            if !(v.is_finite() && v >= 0.0) {
                return Err(cfg(format!("{name} must be >= 0, got {v}")));
            }
            Ok(Duration::from_secs_f64(v / 1e3))
        };
        let mode_s = p.string("mode")?;
        let mode = Mode::parse(&mode_s)
            .ok_or_else(|| cfg(format!("mode {mode_s:?}: lockstep|realtime")))?;
        let fb_s = p.string("fallback")?;
        let fallback = Fallback::parse(&fb_s, &[])
            .ok_or_else(|| cfg(format!("fallback {fb_s:?}: zero|hold")))?;
        let seed = p.i64("seed")? as u64;
        let tau = p.f64("tau")?;
        let k = p.f64("k")?;
        check_runtime("tau", &ParameterValue::Double(tau)).map_err(cfg)?;
        check_runtime("k", &ParameterValue::Double(k)).map_err(cfg)?;
        let k_mode = KMode::parse(
            &p.string("k_mode")?,
            p.f64("target_miss_rate")?,
            p.f64("calibration_fraction")?,
        )
        .map_err(cfg)?;
        let gate_s = p.string("gate")?;
        let gate = GateConfig {
            gate: gate_s.parse().map_err(|e| cfg(format!("{e}")))?,
            tau,
            k,
            seed,
            beta_schedule: p.string("dagger_beta_schedule")?,
            beta_episodes: p.usize("dagger_beta_episodes")? as u32,
            beta_p: p.f64("dagger_beta_p")?,
            safe_threshold: p.f64("safe_threshold")?,
            ..GateConfig::default()
        };
        build_gate(&gate).map_err(|e| cfg(e.to_string()))?;
        let predictor = p.string("predictor")?;
        let learner = learner_config(p, &gate, &bounds)?;
        let record_dir = p.string("record_dir")?;
        Ok(Settings {
            arbiter: ArbiterConfig {
                obs_dim,
                bounds,
                novice_timeout: ms("novice_timeout_ms")?,
                expert_timeout: ms("expert_timeout_ms")?,
                fallback,
                mode,
                seed,
                tau,
                early_buffer: 32,
                step_deadline: None,
                step_window: 1000,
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
            startup_wait: ms("startup_wait_ms")?,
        })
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
    let mc_samples = p.usize("mc_samples")?;
    if mc_samples < 2 {
        return Err(RosError::Config(format!(
            "mc_samples must be >= 2, got {mc_samples}"
        )));
    }
    let predictor = match predictor_s.as_str() {
        "mc_dropout" => PredictorConfig::McDropout(McDropoutConfig {
            samples: mc_samples,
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
            gp.check().map_err(|e| RosError::Config(e.to_string()))?;
            PredictorConfig::Gp(gp)
        }
        "ensemble" => PredictorConfig::Ensemble(EnsembleConfig::default()),
        other => {
            return Err(RosError::Config(format!(
                "predictor {other:?}: mc_dropout|gp|ensemble"
            )))
        }
    };
    let mut c = LearnerConfig::default();
    let hidden = match p.get("novice_hidden") {
        Some(ParameterValue::IntegerArray(h)) => h.clone(),
        _ => vec![16, 16],
    };
    if hidden.is_empty() || hidden.iter().any(|h| *h <= 0) {
        return Err(RosError::Config(format!(
            "novice_hidden must be positive widths, got {hidden:?}"
        )));
    }
    c.novice.hidden = hidden.iter().map(|h| *h as usize).collect();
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
        ..Default::default()
    };
    c.novelty
        .check()
        .map_err(|e| RosError::Config(e.to_string()))?;
    Ok(c)
}

/// The check of a value set at run time (`tau`, `k`); other names are read-only while running.
pub fn check_runtime(name: &str, v: &ParameterValue) -> Result<(), String> {
    match (name, v) {
        ("tau", ParameterValue::Double(x)) if x.is_finite() => Ok(()),
        ("k", ParameterValue::Double(x)) if x.is_finite() && *x >= 0.0 => Ok(()),
        ("tau" | "k", other) => Err(format!(
            "{name} must be a finite double (k >= 0), got {other:?}"
        )),
        _ => Err(format!(
            "{name} cannot be changed while bagger arbiter runs"
        )),
    }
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
        for task in ["reacher", "hopper"] {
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

    #[test]
    fn bad_gp_settings_are_a_clear_error() {
        let set = |name: &str, value: &str| ParamSource::Override {
            name: name.into(),
            value: value.into(),
        };
        let Err(err) = load(&[config("hopper"), set("gp_inducing", "0")]) else {
            panic!("0 inducing points is refused");
        };
        assert!(
            matches!(err, RosError::Config(_)) && err.to_string().contains("inducing"),
            "{err}"
        );
        let Err(err) = load(&[config("hopper"), set("gp_hyper_subset", "1")]) else {
            panic!("a 1-point hyperparameter subset is refused");
        };
        assert!(
            matches!(err, RosError::Config(_)) && err.to_string().contains("subset"),
            "{err}"
        );
    }
}
