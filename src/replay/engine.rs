//! The replay itself: a gate and a model over every step of the bags.
//!
//! Each step becomes a [`core::gate::StepInput`](crate::core::gate::StepInput) exactly as the
//! arbiter builds it: the state, the novice's command when there is one, and whether the expert's
//! command exists. The gate draws its per-step randomness from
//! `core::rng::step_key(seed, episode, step)`, so the same bag, model and seed give the same
//! decisions, bit for bit, here and online.
//!
//! The novice action of a step ([`NoviceSource`]): the bag's novice command, or the model's
//! novice policy run on the state (for bags with no novice topic, or to ask "what would this
//! model have done").
//!
//! Who acts: the gate's actor; an expert choice with no expert command in the bag is a
//! FALLBACK (reason `expert_missing`), and a query needs the expert's command, as in the
//! arbiter (src/arbiter/).

use std::collections::HashMap;

use crate::core::gate::{Actor, Gate, GateDecision, Reason, StepInput};
use crate::core::model::Model;
use crate::msgs::{Decision, Header, Source, Time};
use crate::replay::steps::Step;
use crate::replay::sweep::StepEval;

/// Where a step's novice action comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoviceSource {
    /// The bag's novice command where it has one; the model's policy for bags without a novice
    /// topic.
    Auto,
    /// Only the bag's novice commands (a step without one has no novice).
    Bag,
    /// The model's novice policy on every step.
    Model,
}

impl std::str::FromStr for NoviceSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(NoviceSource::Auto),
            "bag" => Ok(NoviceSource::Bag),
            "model" => Ok(NoviceSource::Model),
            _ => Err(format!("unknown novice source '{s}' (auto, bag, model)")),
        }
    }
}

/// One replayed step.
#[derive(Debug, Clone, Copy)]
pub struct Replayed {
    /// What the gate said.
    pub decision: GateDecision,
    /// Who acts: the gate's actor, or FALLBACK when it chose the expert and the bag has none.
    pub source: Source,
    /// The Decision's reason, as the arbiter words it: the gate's, or `expert_missing` for a
    /// fallback.
    pub reason: &'static str,
    /// A query: the gate asked for the label and the expert's command exists.
    pub query: bool,
    /// `||novice - expert||` when both are known.
    pub error: Option<f64>,
    pub novice_ok: bool,
}

impl Replayed {
    pub fn eval(&self) -> StepEval {
        StepEval {
            mu: self.decision.mu,
            sigma: self.decision.sigma,
            novice_ok: self.novice_ok,
            error: self.error,
        }
    }
}

/// Why a command is not used, as the arbiter's reasons word it (`novice_<why>`, `expert_<why>`):
/// the wrong length for the model's action, or a NaN / infinity. (The arbiter's bounds and its
/// policy-version check are its own parameters, not in the bag; replay does not apply them.)
pub fn check_command(data: &[f64], act_dim: Option<usize>) -> Result<(), &'static str> {
    if act_dim.is_some_and(|d| d != data.len()) {
        return Err("wrong_length");
    }
    if data.iter().any(|x| !x.is_finite()) {
        return Err("nonfinite");
    }
    Ok(())
}

fn novice_reason(why: &'static str) -> &'static str {
    match why {
        "wrong_length" => "novice_wrong_length",
        _ => "novice_nonfinite",
    }
}

fn expert_reason(why: &'static str) -> &'static str {
    match why {
        "wrong_length" => "expert_wrong_length",
        _ => "expert_nonfinite",
    }
}

fn l2(a: &[f64], b: &[f64]) -> Option<f64> {
    if a.len() != b.len() {
        return None;
    }
    let e = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt();
    e.is_finite().then_some(e)
}

/// Runs `gate` over `steps`. `has_novice_topic`: whether the bags had novice commands (for
/// [`NoviceSource::Auto`]). `progress` is called with the number of steps done every 4096 steps
/// and at the end.
pub fn replay(
    gate: &dyn Gate,
    model: Option<&Model>,
    steps: &[Step],
    novice: NoviceSource,
    has_novice_topic: bool,
    progress: &mut dyn FnMut(u64),
) -> Vec<Replayed> {
    let use_model = match novice {
        NoviceSource::Model => true,
        NoviceSource::Bag => false,
        NoviceSource::Auto => !has_novice_topic,
    };
    let act_dim = model.map(|m| m.act_dim());
    let mut out = Vec::with_capacity(steps.len());
    for (i, s) in steps.iter().enumerate() {
        let model_action: Option<Vec<f64>> = if use_model {
            model.and_then(|m| m.novice.try_act(&s.state).ok())
        } else {
            None
        };
        let offered: Option<&[f64]> = if use_model {
            model_action.as_deref()
        } else {
            s.novice.as_deref()
        };
        // Invalid commands count as absent, as in the arbiter.
        let novice_bad = offered.and_then(|n| check_command(n, act_dim).err());
        let novice_action = offered.filter(|_| novice_bad.is_none());
        let expert_bad = s
            .expert
            .as_deref()
            .and_then(|e| check_command(e, act_dim).err());
        let expert = s.expert.as_deref().filter(|_| expert_bad.is_none());
        let input = StepInput {
            episode: s.episode,
            step: s.step,
            state: &s.state,
            novice: novice_action,
            expert_available: expert.is_some(),
        };
        let decision = gate.decide(model, &input);
        let source = match decision.actor {
            Actor::Novice => Source::Novice,
            Actor::Expert if expert.is_some() => Source::Expert,
            Actor::Expert => Source::Fallback,
        };
        let error = match (novice_action, expert) {
            (Some(n), Some(e)) => l2(n, e),
            _ => None,
        };
        let reason = match (source, expert_bad, novice_bad) {
            (Source::Fallback, Some(why), _) => expert_reason(why),
            (Source::Fallback, None, _) => "expert_missing",
            (Source::Expert, _, Some(why)) if decision.reason == Reason::NoviceMissing => {
                novice_reason(why)
            }
            _ => decision.reason.as_str(),
        };
        out.push(Replayed {
            decision,
            source,
            reason,
            query: decision.query && expert.is_some(),
            error,
            novice_ok: novice_action.is_some(),
        });
        if (i + 1) % 4096 == 0 {
            progress((i + 1) as u64);
        }
    }
    progress(steps.len() as u64);
    out
}

/// The Decision message of a replayed step, stamped with the observation's stamp.
pub fn decision_msg(step: &Step, r: &Replayed, model_version: u64) -> Decision {
    Decision {
        header: Header {
            stamp: Time::from_nanos(step.stamp),
            frame_id: String::new(),
        },
        episode: step.episode,
        step: step.step,
        source: r.source.code(),
        mu: r.decision.mu,
        sigma: r.decision.sigma,
        ucb: r.decision.ucb,
        tau: r.decision.tau,
        reason: r.reason.to_owned(),
        query: r.query,
        model_version,
    }
}

/// What a replay found.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Summary {
    pub bags: usize,
    pub steps: usize,
    pub queries: usize,
    pub query_rate: f64,
    pub novice: usize,
    pub expert: usize,
    pub fallback: usize,
    /// Steps where the expert's command (hence the novice's true error) is known.
    pub labelled: usize,
    /// Novice acted although its error was over tau (among the labelled steps).
    pub misses: usize,
    /// misses / labelled; `None` without labels.
    pub miss_rate: Option<f64>,
    /// Every step is labelled, so the miss rate covers the whole replay.
    pub miss_rate_complete: bool,
    pub gate: String,
    pub tau: f64,
    pub seed: u64,
    pub truncated_bags: usize,
    /// Recorded Decisions in the bags compared with the replayed ones (same episode and step).
    pub recorded_compared: usize,
    /// Of those, identical in source, query, reason and the bits of mu, sigma, ucb, tau.
    pub recorded_identical: usize,
    pub first_difference: Option<String>,
}

/// `(labelled, misses)` over `replayed`: the steps whose error is known, and those of them
/// where the novice acted although its error was over tau.
pub fn misses<'a>(replayed: impl IntoIterator<Item = &'a Replayed>) -> (usize, usize) {
    let (mut labelled, mut missed) = (0, 0);
    for r in replayed {
        if let Some(e) = r.error {
            labelled += 1;
            if r.source == Source::Novice && e > r.decision.tau {
                missed += 1;
            }
        }
    }
    (labelled, missed)
}

/// Counts a replay. `recorded` are Decision messages read from the bags.
pub fn summarize(
    gate: &dyn Gate,
    tau: f64,
    seed: u64,
    steps: &[Step],
    replayed: &[Replayed],
    recorded: &[Decision],
) -> Summary {
    let mut s = Summary {
        bags: 0,
        steps: steps.len(),
        queries: 0,
        query_rate: 0.0,
        novice: 0,
        expert: 0,
        fallback: 0,
        labelled: 0,
        misses: 0,
        miss_rate: None,
        miss_rate_complete: false,
        gate: gate.name().to_owned(),
        tau,
        seed,
        truncated_bags: 0,
        recorded_compared: 0,
        recorded_identical: 0,
        first_difference: None,
    };
    for r in replayed {
        if r.query {
            s.queries += 1;
        }
        match r.source {
            Source::Novice => s.novice += 1,
            Source::Expert => s.expert += 1,
            Source::Fallback | Source::Refused => s.fallback += 1,
        }
    }
    (s.labelled, s.misses) = misses(replayed);
    if s.steps > 0 {
        s.query_rate = s.queries as f64 / s.steps as f64;
    }
    if s.labelled > 0 {
        s.miss_rate = Some(s.misses as f64 / s.labelled as f64);
    }
    s.miss_rate_complete = s.steps > 0 && s.labelled == s.steps;
    if !recorded.is_empty() {
        let mut by_key: HashMap<(u32, u32), usize> = HashMap::with_capacity(steps.len());
        for (i, st) in steps.iter().enumerate() {
            by_key.entry((st.episode, st.step)).or_insert(i);
        }
        // A REFUSED Decision answers an observation the arbiter refused, not a step.
        for d in recorded
            .iter()
            .filter(|d| d.source != Source::Refused.code())
        {
            let Some(&i) = by_key.get(&(d.episode, d.step)) else {
                continue;
            };
            s.recorded_compared += 1;
            let mine = decision_msg(&steps[i], &replayed[i], d.model_version);
            if same_decision(&mine, d) {
                s.recorded_identical += 1;
            } else if s.first_difference.is_none() {
                s.first_difference = Some(format!(
                    "episode {} step {}: recorded {} {} mu {} sigma {}, replayed {} {} mu {} sigma {}",
                    d.episode,
                    d.step,
                    Source::from_code(d.source).map(|x| x.as_str()).unwrap_or("?"),
                    d.reason,
                    d.mu,
                    d.sigma,
                    Source::from_code(mine.source)
                        .map(|x| x.as_str())
                        .unwrap_or("?"),
                    mine.reason,
                    mine.mu,
                    mine.sigma
                ));
            }
        }
    }
    s
}

fn same_f(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

/// Same decision: source, query, reason, and mu, sigma, ucb, tau bit for bit (NaN equals NaN).
pub fn same_decision(a: &Decision, b: &Decision) -> bool {
    a.source == b.source
        && a.query == b.query
        && a.reason == b.reason
        && same_f(a.mu, b.mu)
        && same_f(a.sigma, b.sigma)
        && same_f(a.ucb, b.ucb)
        && same_f(a.tau, b.tau)
}
