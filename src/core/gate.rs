//! Gates: who acts at a step, and whether the state becomes a query (labelled by the expert
//! and added to D).
//!
//! | gate | novice acts when | query (state labelled) |
//! |---|---|---|
//! | [`BaggerGate`] | `mu + k sigma <= tau` | whenever the expert acts |
//! | [`DaggerGate`] | coin >= beta_i (beta by episode: linear or exponential) | every state |
//! | [`SafeDaggerGate`] | classifier says safe (P(unsafe) <= threshold) | whenever the expert acts |
//! | [`ExpertOnly`] | never | if `label` |
//! | [`NoviceOnly`] | always (if a novice command exists) | never |
//!
//! Every gate sends the expert when there is no model or no fresh novice command. A query is
//! only requested when an expert command is available (`expert_available`); the arbiter turns
//! "expert, but no valid expert" into its fallback.

use serde::{Deserialize, Serialize};

use super::model::Model;
use super::rng;

/// Who acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Actor {
    Novice,
    Expert,
}

/// Why a gate decided as it did; [`Reason::as_str`] is the Decision message's `reason`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reason {
    /// No model trained yet.
    NoModel,
    /// No fresh, valid novice command for this step.
    NoviceMissing,
    /// The model has no error predictor.
    NoPredictor,
    /// The predictor gave NaN / inf (e.g. a state of the wrong length).
    PredictorNonFinite,
    UcbWithinTau,
    UcbAboveTau,
    /// DAgger's coin chose the expert (probability beta_i).
    DaggerExpert,
    DaggerNovice,
    /// The model has no safety classifier.
    NoClassifier,
    SafetyUnsafe,
    SafetySafe,
    ExpertOnly,
    NoviceOnly,
}

impl Reason {
    pub fn as_str(&self) -> &'static str {
        match self {
            Reason::NoModel => "no_model",
            Reason::NoviceMissing => "novice_missing",
            Reason::NoPredictor => "no_predictor",
            Reason::PredictorNonFinite => "predictor_non_finite",
            Reason::UcbWithinTau => "ucb_within_tau",
            Reason::UcbAboveTau => "ucb_above_tau",
            Reason::DaggerExpert => "dagger_beta_expert",
            Reason::DaggerNovice => "dagger_beta_novice",
            Reason::NoClassifier => "no_classifier",
            Reason::SafetyUnsafe => "safety_unsafe",
            Reason::SafetySafe => "safety_safe",
            Reason::ExpertOnly => "expert_only",
            Reason::NoviceOnly => "novice_only",
        }
    }

    /// Every reason, for documentation and tests.
    pub const ALL: [Reason; 13] = [
        Reason::NoModel,
        Reason::NoviceMissing,
        Reason::NoPredictor,
        Reason::PredictorNonFinite,
        Reason::UcbWithinTau,
        Reason::UcbAboveTau,
        Reason::DaggerExpert,
        Reason::DaggerNovice,
        Reason::NoClassifier,
        Reason::SafetyUnsafe,
        Reason::SafetySafe,
        Reason::ExpertOnly,
        Reason::NoviceOnly,
    ];
}

impl std::fmt::Display for Reason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One step as the gate sees it.
#[derive(Debug, Clone, Copy)]
pub struct StepInput<'a> {
    pub episode: u32,
    pub step: u32,
    pub state: &'a [f64],
    /// The novice's command, `Some` only when fresh and valid (the arbiter checked it).
    pub novice: Option<&'a [f64]>,
    pub expert_available: bool,
}

/// A gate's decision. `mu`, `sigma`, `ucb` are NaN when no predictor was evaluated; `tau` is
/// NaN for gates without one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateDecision {
    pub actor: Actor,
    pub query: bool,
    pub mu: f64,
    pub sigma: f64,
    pub ucb: f64,
    pub tau: f64,
    pub reason: Reason,
}

impl GateDecision {
    fn expert(reason: Reason, query: bool, tau: f64) -> Self {
        GateDecision {
            actor: Actor::Expert,
            query,
            mu: f64::NAN,
            sigma: f64::NAN,
            ucb: f64::NAN,
            tau,
            reason,
        }
    }
    fn novice(reason: Reason, query: bool, tau: f64) -> Self {
        GateDecision {
            actor: Actor::Novice,
            query,
            mu: f64::NAN,
            sigma: f64::NAN,
            ucb: f64::NAN,
            tau,
            reason,
        }
    }

    /// Bit-level equality (NaN == NaN), for determinism checks.
    pub fn same_bits(&self, o: &GateDecision) -> bool {
        self.actor == o.actor
            && self.query == o.query
            && self.reason == o.reason
            && self.mu.to_bits() == o.mu.to_bits()
            && self.sigma.to_bits() == o.sigma.to_bits()
            && self.ucb.to_bits() == o.ucb.to_bits()
            && self.tau.to_bits() == o.tau.to_bits()
    }
}

/// A gating rule. The gate owns its threshold: [`Gate::tau`] is what callers report for steps
/// the gate did not decide.
pub trait Gate: Send + Sync {
    fn name(&self) -> &'static str;
    fn decide(&self, model: Option<&Model>, input: &StepInput) -> GateDecision;
    /// The error bound the gate compares against; NaN for gates without one (as in their
    /// decisions).
    fn tau(&self) -> f64 {
        f64::NAN
    }
}

/// BAgger: the novice acts iff `mu + k sigma <= tau`.
#[derive(Debug, Clone, PartialEq)]
pub struct BaggerGate {
    pub tau: f64,
    pub k: f64,
    /// Run seed: the predictor's key at a step is `step_key(seed, episode, step)`.
    pub seed: u64,
}

impl BaggerGate {
    pub fn new(tau: f64) -> Self {
        BaggerGate {
            tau,
            k: 2.0,
            seed: 0,
        }
    }
}

impl Gate for BaggerGate {
    fn name(&self) -> &'static str {
        "bagger"
    }

    fn tau(&self) -> f64 {
        self.tau
    }

    fn decide(&self, model: Option<&Model>, input: &StepInput) -> GateDecision {
        let q = input.expert_available;
        let Some(model) = model else {
            return GateDecision::expert(Reason::NoModel, q, self.tau);
        };
        let Some(pred) = &model.predictor else {
            return GateDecision::expert(Reason::NoPredictor, q, self.tau);
        };
        let est = model.estimate(
            pred,
            input.state,
            rng::step_key(self.seed, input.episode, input.step),
        );
        let ucb = est.ucb(self.k);
        let with = |actor, query, reason| GateDecision {
            actor,
            query,
            mu: est.mu,
            sigma: est.sigma,
            ucb,
            tau: self.tau,
            reason,
        };
        if !ucb.is_finite() {
            return with(Actor::Expert, q, Reason::PredictorNonFinite);
        }
        if ucb > self.tau {
            return with(Actor::Expert, q, Reason::UcbAboveTau);
        }
        if input.novice.is_none() {
            return with(Actor::Expert, q, Reason::NoviceMissing);
        }
        with(Actor::Novice, false, Reason::UcbWithinTau)
    }
}

/// Which DAgger schedule a [`GateConfig`] asks for (the `dagger_beta_schedule` parameter); its
/// numbers are `beta_episodes` / `beta_p`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BetaScheduleKind {
    Linear,
    Exponential,
}

impl BetaScheduleKind {
    pub fn as_str(self) -> &'static str {
        match self {
            BetaScheduleKind::Linear => "linear",
            BetaScheduleKind::Exponential => "exponential",
        }
    }
}

impl std::str::FromStr for BetaScheduleKind {
    type Err = GateError;
    fn from_str(s: &str) -> Result<Self, GateError> {
        match s {
            "linear" => Ok(BetaScheduleKind::Linear),
            "exponential" => Ok(BetaScheduleKind::Exponential),
            other => Err(GateError::UnknownBetaSchedule(other.to_owned())),
        }
    }
}

/// DAgger's mixing schedule: beta_i for episode i (0-based).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum BetaSchedule {
    /// beta_i = max(0, 1 - i / episodes).
    Linear { episodes: u32 },
    /// beta_i = p^i.
    Exponential { p: f64 },
}

impl BetaSchedule {
    pub fn beta(&self, episode: u32) -> f64 {
        match *self {
            BetaSchedule::Linear { episodes } => {
                if episodes == 0 {
                    0.0
                } else {
                    (1.0 - episode as f64 / episodes as f64).max(0.0)
                }
            }
            BetaSchedule::Exponential { p } => p.powi(episode.min(i32::MAX as u32) as i32),
        }
    }
}

/// DAgger: the expert acts with probability beta_i; every visited state is labelled.
#[derive(Debug, Clone, PartialEq)]
pub struct DaggerGate {
    pub schedule: BetaSchedule,
    pub seed: u64,
}

impl Gate for DaggerGate {
    fn name(&self) -> &'static str {
        "dagger"
    }

    fn decide(&self, model: Option<&Model>, input: &StepInput) -> GateDecision {
        let q = input.expert_available;
        if model.is_none() {
            return GateDecision::expert(Reason::NoModel, q, f64::NAN);
        }
        if input.novice.is_none() {
            return GateDecision::expert(Reason::NoviceMissing, q, f64::NAN);
        }
        let mut r = rng::rng_from_key(rng::derive(
            rng::step_key(self.seed, input.episode, input.step),
            0xDA66,
        ));
        if rng::uniform(&mut r) < self.schedule.beta(input.episode) {
            GateDecision::expert(Reason::DaggerExpert, q, f64::NAN)
        } else {
            GateDecision::novice(Reason::DaggerNovice, q, f64::NAN)
        }
    }
}

/// SafeDAgger: the expert acts (and is queried) where the classifier says unsafe.
#[derive(Debug, Clone, PartialEq)]
pub struct SafeDaggerGate {
    /// P(unsafe) above which the expert acts.
    pub threshold: f64,
}

impl Gate for SafeDaggerGate {
    fn name(&self) -> &'static str {
        "safe_dagger"
    }

    fn decide(&self, model: Option<&Model>, input: &StepInput) -> GateDecision {
        let q = input.expert_available;
        let Some(model) = model else {
            return GateDecision::expert(Reason::NoModel, q, f64::NAN);
        };
        let Some(cls) = &model.safety else {
            return GateDecision::expert(Reason::NoClassifier, q, f64::NAN);
        };
        let p = cls.prob_unsafe(input.state);
        let mut d = if !p.is_finite() {
            GateDecision::expert(Reason::PredictorNonFinite, q, f64::NAN)
        } else if p > self.threshold {
            GateDecision::expert(Reason::SafetyUnsafe, q, f64::NAN)
        } else if input.novice.is_none() {
            GateDecision::expert(Reason::NoviceMissing, q, f64::NAN)
        } else {
            GateDecision::novice(Reason::SafetySafe, false, f64::NAN)
        };
        // report P(unsafe) as mu (no sigma for a classifier)
        d.mu = p;
        d
    }
}

/// The expert always acts (evaluation, or collecting demonstrations when `label`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ExpertOnly {
    pub label: bool,
}

impl Gate for ExpertOnly {
    fn name(&self) -> &'static str {
        "expert_only"
    }
    fn decide(&self, _model: Option<&Model>, input: &StepInput) -> GateDecision {
        GateDecision::expert(
            Reason::ExpertOnly,
            self.label && input.expert_available,
            f64::NAN,
        )
    }
}

/// The novice always acts when it has a command (evaluation); nothing is labelled.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NoviceOnly;

impl Gate for NoviceOnly {
    fn name(&self) -> &'static str {
        "novice_only"
    }
    fn decide(&self, model: Option<&Model>, input: &StepInput) -> GateDecision {
        if model.is_none() {
            return GateDecision::expert(Reason::NoModel, false, f64::NAN);
        }
        if input.novice.is_none() {
            return GateDecision::expert(Reason::NoviceMissing, false, f64::NAN);
        }
        GateDecision::novice(Reason::NoviceOnly, false, f64::NAN)
    }
}

/// Which gate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GateKind {
    Bagger,
    Dagger,
    SafeDagger,
    ExpertOnly,
    NoviceOnly,
}

impl std::str::FromStr for GateKind {
    type Err = GateError;
    fn from_str(s: &str) -> Result<Self, GateError> {
        Ok(match s {
            "bagger" => GateKind::Bagger,
            "dagger" => GateKind::Dagger,
            "safe_dagger" | "safedagger" => GateKind::SafeDagger,
            "expert_only" | "expert" => GateKind::ExpertOnly,
            "novice_only" | "novice" => GateKind::NoviceOnly,
            other => return Err(GateError::UnknownGate(other.to_string())),
        })
    }
}

/// Flat gate settings (one field per ROS parameter), with defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GateConfig {
    pub gate: GateKind,
    pub tau: f64,
    pub k: f64,
    pub seed: u64,
    /// DAgger schedule.
    pub beta_schedule: BetaScheduleKind,
    /// Linear: beta reaches 0 at this episode.
    pub beta_episodes: u32,
    /// Exponential: beta_i = beta_p^i.
    pub beta_p: f64,
    pub safe_threshold: f64,
    /// ExpertOnly labels the states it visits.
    pub expert_label: bool,
}

impl Default for GateConfig {
    fn default() -> Self {
        GateConfig {
            gate: GateKind::Bagger,
            tau: 0.15,
            k: 2.0,
            seed: 0,
            beta_schedule: BetaScheduleKind::Exponential,
            beta_episodes: 50,
            beta_p: 0.9,
            safe_threshold: 0.5,
            expert_label: false,
        }
    }
}

/// Errors of [`build_gate`].
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GateError {
    #[error("unknown gate {0:?} (bagger, dagger, safe_dagger, expert_only, novice_only)")]
    UnknownGate(String),
    #[error("unknown dagger_beta_schedule {0:?} (linear, exponential)")]
    UnknownBetaSchedule(String),
    #[error("invalid {name}: {value}")]
    Invalid { name: &'static str, value: String },
}

/// Builds the configured gate, checking its parameters.
pub fn build_gate(cfg: &GateConfig) -> Result<Box<dyn Gate>, GateError> {
    let bad = |name, value: String| Err(GateError::Invalid { name, value });
    Ok(match cfg.gate {
        GateKind::Bagger => {
            if !cfg.tau.is_finite() {
                return bad("tau", cfg.tau.to_string());
            }
            if !(cfg.k.is_finite() && cfg.k >= 0.0) {
                return bad("k", cfg.k.to_string());
            }
            Box::new(BaggerGate {
                tau: cfg.tau,
                k: cfg.k,
                seed: cfg.seed,
            })
        }
        GateKind::Dagger => {
            let schedule = match cfg.beta_schedule {
                BetaScheduleKind::Linear => BetaSchedule::Linear {
                    episodes: cfg.beta_episodes,
                },
                BetaScheduleKind::Exponential => {
                    if !(0.0..=1.0).contains(&cfg.beta_p) {
                        return bad("beta_p", cfg.beta_p.to_string());
                    }
                    BetaSchedule::Exponential { p: cfg.beta_p }
                }
            };
            Box::new(DaggerGate {
                schedule,
                seed: cfg.seed,
            })
        }
        GateKind::SafeDagger => {
            if !(0.0..=1.0).contains(&cfg.safe_threshold) {
                return bad("safe_threshold", cfg.safe_threshold.to_string());
            }
            Box::new(SafeDaggerGate {
                threshold: cfg.safe_threshold,
            })
        }
        GateKind::ExpertOnly => Box::new(ExpertOnly {
            label: cfg.expert_label,
        }),
        GateKind::NoviceOnly => Box::new(NoviceOnly),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gate_owns_tau() {
        let g = build_gate(&GateConfig {
            tau: 0.3,
            ..GateConfig::default()
        })
        .unwrap();
        assert_eq!(g.tau(), 0.3);
        for gate in [GateKind::Dagger, GateKind::ExpertOnly, GateKind::NoviceOnly] {
            let g = build_gate(&GateConfig {
                gate,
                tau: 0.3,
                ..GateConfig::default()
            })
            .unwrap();
            assert!(g.tau().is_nan(), "{}", g.name());
        }
    }

    #[test]
    fn beta_schedule_parses_to_its_enum() {
        assert_eq!("linear".parse(), Ok(BetaScheduleKind::Linear));
        assert_eq!("exponential".parse(), Ok(BetaScheduleKind::Exponential));
        assert_eq!(
            "cubic".parse::<BetaScheduleKind>(),
            Err(GateError::UnknownBetaSchedule("cubic".into()))
        );
        let c: GateConfig = serde_json::from_str(r#"{"beta_schedule": "linear"}"#).unwrap();
        assert_eq!(c.beta_schedule, BetaScheduleKind::Linear);
        assert!(serde_json::from_str::<GateConfig>(r#"{"beta_schedule": "cubic"}"#).is_err());
    }
}
