//! The whole loop on a synthetic control task: BAgger's queries fall episode after episode,
//! the novice's true error stays under tau where it acts, and the same seed gives the same
//! decisions twice. Also the other gates on trained models, and model files.

use bagger::core::gate::{
    build_gate, Actor, BaggerGate, BetaSchedule, DaggerGate, ExpertOnly, Gate, GateConfig,
    GateKind, NoviceOnly, Reason, SafeDaggerGate, StepInput,
};
use bagger::core::learner::{Learner, LearnerConfig};
use bagger::core::model::Model;
use bagger::core::nn::TrainConfig;
use bagger::core::policy::PolicyConfig;
use bagger::core::predictor::{Calibration, McDropoutConfig, PredictorConfig};
use bagger::core::rng;
use bagger::core::safety::SafetyConfig;
use bagger::core::Dataset;

const T: u32 = 120;

/// A nonlinear expert on a 4-d state.
fn expert(s: &[f64]) -> [f64; 2] {
    [
        (2.0 * s[0] + s[1] * s[2]).tanh(),
        (2.0 * s[2]).sin() * s[3].cos() + 0.3 * s[0] * s[3],
    ]
}

/// Linear-ish dynamics driven by the applied action plus process noise.
fn step(s: &[f64; 4], a: &[f64], r: &mut rng::CoreRng) -> [f64; 4] {
    let w = |r: &mut rng::CoreRng| 0.05 * rng::normal(r);
    [
        (0.9 * s[0] - 0.2 * a[0] + w(r)).clamp(-2.0, 2.0),
        (0.9 * s[1] + 0.1 * s[0] + w(r)).clamp(-2.0, 2.0),
        (0.95 * s[2] - 0.2 * s[3] - 0.2 * a[1] + w(r)).clamp(-2.0, 2.0),
        (0.95 * s[3] + 0.2 * s[2] + w(r)).clamp(-2.0, 2.0),
    ]
}

fn start(r: &mut rng::CoreRng) -> [f64; 4] {
    [0.0; 4].map(|_| rng::uniform(r) * 4.0 - 2.0)
}

struct EpisodeStats {
    queries: usize,
    novice_steps: usize,
    novice_violations: usize,
    novice_error_sum: f64,
    decisions: Vec<(Actor, bool, u64, u64)>,
}

fn run_episode(
    gate: &dyn Gate,
    model: Option<&Model>,
    episode: u32,
    d: &mut Dataset,
    tau: f64,
) -> EpisodeStats {
    let mut r = rng::rng_from_key(rng::derive(1000, episode as u64));
    let mut s = start(&mut r);
    // an episode is four rollouts of T / 4 steps from random starts (less variance per episode)
    let mut st = EpisodeStats {
        queries: 0,
        novice_steps: 0,
        novice_violations: 0,
        novice_error_sum: 0.0,
        decisions: Vec::new(),
    };
    for k in 0..T {
        if k % (T / 4) == 0 {
            s = start(&mut r);
        }
        let a_exp = expert(&s);
        let a_nov = model.map(|m| m.novice.act(&s));
        let dec = gate.decide(
            model,
            &StepInput {
                episode,
                step: k,
                state: &s,
                novice: a_nov.as_deref(),
                expert_available: true,
            },
        );
        st.decisions
            .push((dec.actor, dec.query, dec.mu.to_bits(), dec.sigma.to_bits()));
        let applied: Vec<f64> = match dec.actor {
            Actor::Novice => {
                let a = a_nov.clone().unwrap();
                let err = ((a[0] - a_exp[0]).powi(2) + (a[1] - a_exp[1]).powi(2)).sqrt();
                st.novice_steps += 1;
                st.novice_violations += usize::from(err > tau);
                st.novice_error_sum += err;
                a
            }
            Actor::Expert => a_exp.to_vec(),
        };
        if dec.query {
            d.push(&s, &a_exp).unwrap();
            st.queries += 1;
        }
        s = step(&s, &applied, &mut r);
    }
    st
}

fn learner() -> Learner {
    // the paper's psi: the raw MC-dropout spread, no held-out sigma calibration
    let mut mc = McDropoutConfig {
        calibration: Calibration::None,
        ..McDropoutConfig::default()
    };
    mc.train.epochs = 80;
    mc.train.patience = 15;
    Learner::new(LearnerConfig {
        novice: PolicyConfig {
            hidden: vec![32, 32],
            train: TrainConfig {
                epochs: 120,
                patience: 20,
                ..TrainConfig::default()
            },
        },
        predictor: Some(PredictorConfig::McDropout(mc)),
        oof_folds: 3,
        ..LearnerConfig::default()
    })
}

/// Runs BAgger for `episodes`; returns per-episode stats.
fn bagger_run(seed: u64, episodes: u32, tau: f64) -> Vec<EpisodeStats> {
    let learner = learner();
    let gate = BaggerGate { tau, k: 2.0, seed };
    let mut d = Dataset::new(4, 2);
    let mut out = Vec::new();
    // episode 0: no model yet, the expert acts and every state is a query
    out.push(run_episode(&gate, None, 0, &mut d, tau));
    for e in 1..episodes {
        let (model, rep) = learner.train(&d, e as u64, seed).unwrap();
        assert_eq!(rep.samples, d.len());
        out.push(run_episode(&gate, Some(&model), e, &mut d, tau));
    }
    out
}

#[test]
fn bagger_queries_fall_and_novice_error_stays_under_tau() {
    let tau = 0.15;
    let stats = bagger_run(7, 12, tau);
    let q: Vec<usize> = stats.iter().map(|s| s.queries).collect();
    eprintln!("queries per episode: {q:?}");

    assert_eq!(q[0], T as usize, "without a model every state is a query");
    let first = q[1] + q[2] + q[3];
    let last: usize = q[q.len() - 3..].iter().sum();
    assert!(last * 2 < first, "queries did not fall: {q:?}");
    assert!(
        q.last().copied().unwrap() < T as usize / 2,
        "still mostly queries at the end: {q:?}"
    );
    let novice: usize = stats.iter().map(|s| s.novice_steps).sum();
    let bad: usize = stats.iter().map(|s| s.novice_violations).sum();
    eprintln!("novice acted {novice} steps, {bad} with error > tau");
    assert!(
        novice > T as usize * 2,
        "novice hardly acted ({novice} steps)"
    );
    let mean_err = stats.iter().map(|s| s.novice_error_sum).sum::<f64>() / novice as f64;
    eprintln!("mean novice error where it acted {mean_err:.4} (tau {tau})");
    assert!(
        mean_err < 0.5 * tau,
        "mean novice error {mean_err} where it acted"
    );
    // the novice acts on states it visits itself, off the training distribution: MC dropout's
    // UCB is not a guarantee there; measured 60 / 702 (8.5 %) on this task
    assert!(
        (bad as f64) < 0.10 * novice as f64,
        "{bad} of {novice} novice steps had error > tau"
    );
}

#[test]
fn same_seed_gives_identical_decisions() {
    let a = bagger_run(3, 3, 0.15);
    let b = bagger_run(3, 3, 0.15);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.decisions, y.decisions);
    }
    let c = bagger_run(4, 3, 0.15);
    assert!(
        a.iter().zip(&c).any(|(x, y)| x.decisions != y.decisions),
        "a different seed changes something"
    );
}

fn trained_model(with_safety: bool) -> (Model, Dataset) {
    let mut d = Dataset::new(4, 2);
    let mut r = rng::rng_from_key(5);
    for _ in 0..300 {
        let s = start(&mut r);
        d.push(&s, &expert(&s)).unwrap();
    }
    let mut cfg = learner().config().clone();
    cfg.oof_folds = 0;
    if with_safety {
        cfg.safety = Some(SafetyConfig {
            tau_safe: 0.05,
            ..SafetyConfig::default()
        });
    }
    cfg.action_low = Some(vec![-0.9, -0.9]);
    cfg.action_high = Some(vec![0.9, 0.9]);
    let (m, _) = Learner::new(cfg).train(&d, 1, 11).unwrap();
    (m, d)
}

/// Two models trained alike are the same file, byte for byte (the safetensors header's
/// metadata comes from a HashMap; its keys are sorted before writing).
#[test]
fn identically_trained_models_are_identical_files() {
    let (a, _) = trained_model(true);
    let (b, _) = trained_model(true);
    assert_eq!(a, b);
    for _ in 0..4 {
        assert_eq!(a.to_bytes().unwrap(), b.to_bytes().unwrap());
    }
}

#[test]
fn model_files_round_trip() {
    let (m, _) = trained_model(true);
    let bytes = m.to_bytes().unwrap();
    let back = Model::from_bytes(&bytes).unwrap();
    assert_eq!(m, back);
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.safetensors");
    m.save(&p).unwrap();
    let loaded = Model::load(&p).unwrap();
    assert_eq!(loaded, m);
    let gate = BaggerGate {
        tau: 0.15,
        k: 2.0,
        seed: 1,
    };
    let s = [0.1, 0.2, -0.3, 0.4];
    let nov = m.novice.act(&s);
    assert!(nov.iter().all(|v| v.abs() <= 0.9), "clipped to bounds");
    let inp = StepInput {
        episode: 2,
        step: 5,
        state: &s,
        novice: Some(&nov),
        expert_available: true,
    };
    assert!(gate
        .decide(Some(&m), &inp)
        .same_bits(&gate.decide(Some(&loaded), &inp)));
    // corrupt files are errors, not panics
    assert!(Model::from_bytes(&bytes[..bytes.len() / 2]).is_err());
    assert!(Model::from_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}      ").is_err());
    let mut bad = bytes.clone();
    let n = bad.len();
    bad[n - 8..].copy_from_slice(&f64::NAN.to_le_bytes());
    assert!(
        Model::from_bytes(&bad).is_err(),
        "non-finite weights are rejected"
    );
}

#[test]
fn gates_decide_with_reasons() {
    let (m, _) = trained_model(true);
    let s = [0.1, 0.2, -0.3, 0.4];
    let nov = m.novice.act(&s);
    let with = StepInput {
        episode: 0,
        step: 0,
        state: &s,
        novice: Some(&nov),
        expert_available: true,
    };
    let without = StepInput {
        novice: None,
        ..with
    };

    let b = BaggerGate {
        tau: 1e9,
        k: 2.0,
        seed: 0,
    };
    let d = b.decide(Some(&m), &with);
    assert_eq!(
        (d.actor, d.query, d.reason.as_str()),
        (Actor::Novice, false, "ucb_within_tau")
    );
    assert!((d.ucb - (d.mu + 2.0 * d.sigma)).abs() < 1e-12 && d.sigma > 0.0);
    let d = BaggerGate {
        tau: -1.0,
        ..b.clone()
    }
    .decide(Some(&m), &with);
    assert_eq!(
        (d.actor, d.query, d.reason),
        (Actor::Expert, true, Reason::UcbAboveTau)
    );
    assert_eq!(b.decide(Some(&m), &without).reason, Reason::NoviceMissing);
    assert_eq!(b.decide(None, &with).reason.as_str(), "no_model");
    assert!(b.decide(None, &with).mu.is_nan());
    let no_psi = Model {
        predictor: None,
        ..m.clone()
    };
    assert_eq!(b.decide(Some(&no_psi), &with).reason, Reason::NoPredictor);
    let short = StepInput {
        state: &s[..2],
        ..with
    };
    assert_eq!(
        b.decide(Some(&m), &short).reason,
        Reason::PredictorNonFinite
    );
    let no_expert = StepInput {
        expert_available: false,
        ..with
    };
    assert!(
        !BaggerGate {
            tau: -1.0,
            ..b.clone()
        }
        .decide(Some(&m), &no_expert)
        .query
    );

    // DAgger: every state labelled; beta_0 = 1 -> expert; beta = 0 -> novice
    let dg = DaggerGate {
        schedule: BetaSchedule::Exponential { p: 0.5 },
        seed: 0,
    };
    let d = dg.decide(Some(&m), &with);
    assert_eq!(
        (d.actor, d.query, d.reason.as_str()),
        (Actor::Expert, true, "dagger_beta_expert")
    );
    let late = StepInput {
        episode: 60,
        ..with
    };
    let d = dg.decide(Some(&m), &late);
    assert_eq!((d.actor, d.query), (Actor::Novice, true));
    assert_eq!(BetaSchedule::Linear { episodes: 10 }.beta(5), 0.5);
    // the coin: about beta of the steps go to the expert
    let mid = DaggerGate {
        schedule: BetaSchedule::Linear { episodes: 2 },
        seed: 9,
    };
    let experts = (0..2000)
        .filter(|&k| {
            mid.decide(
                Some(&m),
                &StepInput {
                    episode: 1,
                    step: k,
                    ..with
                },
            )
            .actor
                == Actor::Expert
        })
        .count();
    assert!(
        (900..1100).contains(&experts),
        "{experts} of 2000 with beta 0.5"
    );

    // SafeDAgger
    let sg = SafeDaggerGate { threshold: 0.5 };
    let d = sg.decide(Some(&m), &with);
    assert!(d.mu >= 0.0 && d.mu <= 1.0, "P(unsafe) reported as mu");
    assert!(matches!(
        d.reason,
        Reason::SafetySafe | Reason::SafetyUnsafe
    ));
    assert_eq!(d.query, d.actor == Actor::Expert);
    assert_eq!(
        sg.decide(
            Some(&Model {
                safety: None,
                ..m.clone()
            }),
            &with
        )
        .reason,
        Reason::NoClassifier
    );
    assert_eq!(
        SafeDaggerGate { threshold: 1.0 }
            .decide(Some(&m), &with)
            .actor,
        Actor::Novice
    );

    assert!(!ExpertOnly { label: false }.decide(Some(&m), &with).query);
    assert!(ExpertOnly { label: true }.decide(Some(&m), &with).query);
    assert_eq!(NoviceOnly.decide(Some(&m), &with).actor, Actor::Novice);
    assert_eq!(
        NoviceOnly.decide(Some(&m), &without).reason,
        Reason::NoviceMissing
    );

    // configs
    let g = build_gate(&GateConfig {
        gate: GateKind::Dagger,
        beta_schedule: "linear".parse().unwrap(),
        ..GateConfig::default()
    })
    .unwrap();
    assert_eq!(g.name(), "dagger");
    // An unknown schedule is refused where the string is parsed.
    assert!("cubic"
        .parse::<bagger::core::gate::BetaScheduleKind>()
        .is_err());
    assert!(build_gate(&GateConfig {
        tau: f64::NAN,
        ..GateConfig::default()
    })
    .is_err());
    let c: GateConfig =
        serde_json::from_str(r#"{"gate": "safe_dagger", "safe_threshold": 0.3}"#).unwrap();
    assert_eq!(build_gate(&c).unwrap().name(), "safe_dagger");
    assert_eq!(
        "expert_only".parse::<GateKind>().unwrap(),
        GateKind::ExpertOnly
    );
    let names: std::collections::BTreeSet<&str> = Reason::ALL.iter().map(|r| r.as_str()).collect();
    assert_eq!(
        names.len(),
        Reason::ALL.len(),
        "reason strings are distinct"
    );
}

#[test]
fn gp_predictor_in_the_learner() {
    let mut d = Dataset::new(4, 2);
    let mut r = rng::rng_from_key(6);
    for _ in 0..400 {
        let s = start(&mut r);
        d.push(&s, &expert(&s)).unwrap();
    }
    let mut cfg = learner().config().clone();
    cfg.oof_folds = 0;
    cfg.predictor = Some(PredictorConfig::Gp(bagger::core::predictor::GpConfig {
        exact_max: 300,
        inducing: 100,
        hyper_subset: 200,
        restarts: 0,
        ..Default::default()
    }));
    let (m, rep) = Learner::new(cfg).train(&d, 3, 1).unwrap();
    assert_eq!(rep.predictor.as_deref(), Some("sparse_gp"));
    let back = Model::from_bytes(&m.to_bytes().unwrap()).unwrap();
    assert_eq!(back, m);
    assert!(Learner::new(LearnerConfig::default())
        .train(&Dataset::new(4, 2), 0, 0)
        .is_err());
}
