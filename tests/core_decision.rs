//! The MC-dropout decision's determinism (issue 14): the f32 hot path gives the same bits on
//! every instruction-set path the CPU has (AVX-512, AVX2 + FMA, portable), and the same seed
//! gives the same decisions, bit for bit, from two separate trainings and from the model file
//! a replay loads.

use bagger::core::gate::{BaggerGate, Gate, StepInput};
use bagger::core::learner::{Learner, LearnerConfig};
use bagger::core::nn::{Loss, Mlp, MlpSpec, TrainConfig};
use bagger::core::policy::PolicyConfig;
use bagger::core::predictor::{McDropout, McDropoutConfig, McKernel, PredictorConfig};
use bagger::core::{rng, Actor, Dataset, Model};

fn state(d: usize, i: u64) -> Vec<f64> {
    let mut r = rng::rng_from_key(i);
    (0..d).map(|_| 2.0 * rng::normal(&mut r)).collect()
}

#[test]
fn every_kernel_gives_the_same_bits() {
    let kernels = [McKernel::Portable, McKernel::Avx2Fma, McKernel::Avx512];
    let avail: Vec<McKernel> = kernels.into_iter().filter(|k| k.available()).collect();
    eprintln!("kernels on this CPU: {avail:?}");
    // widths and M that take every block path (4 registers, single registers, padding)
    for (hidden, m, p) in [
        (vec![16, 16], 32, 0.2),
        (vec![7, 5, 9], 13, 0.2),
        (vec![12], 3, 0.3),
        (vec![33, 40], 40, 0.1),
        (vec![8], 4, 0.0),
    ] {
        let net = Mlp::new(MlpSpec::new(11, &hidden, 1, p), Loss::Mse, 5).unwrap();
        let psi = McDropout::new(net, m, 0.0, 1.0).unwrap();
        for key in [0u64, 7, 0xDEAD_BEEF, u64::MAX] {
            let s = state(11, key);
            let mut want = vec![0.0; m];
            psi.sample_outputs_with(McKernel::Portable, &s, key, &mut want);
            assert!(want.iter().all(|v| v.is_finite()));
            for k in &avail {
                let mut got = vec![0.0; m];
                psi.sample_outputs_with(*k, &s, key, &mut got);
                let same = got
                    .iter()
                    .zip(&want)
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(
                    same,
                    "{hidden:?} M={m} key={key} {k:?}: {got:?} vs {want:?}"
                );
            }
            let mut auto = vec![0.0; m];
            psi.sample_outputs(&s, key, &mut auto);
            assert_eq!(
                auto.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                want.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
        }
    }
}

fn train(seed: u64) -> Model {
    let mut d = Dataset::new(11, 2);
    for i in 0..300 {
        let s = state(11, 1000 + i);
        let a = [(s[0] * s[1]).tanh(), (0.5 * s[2]).sin()];
        d.push(&s, &a).unwrap();
    }
    let train = TrainConfig {
        epochs: 5,
        patience: 0,
        min_steps: 0,
        ..TrainConfig::default()
    };
    let mc = McDropoutConfig {
        train: train.clone(),
        ..McDropoutConfig::default()
    };
    let learner = Learner::new(LearnerConfig {
        novice: PolicyConfig {
            hidden: vec![16, 16],
            train,
        },
        predictor: Some(PredictorConfig::McDropout(mc)),
        ..LearnerConfig::default()
    });
    learner.train(&d, seed, 1).unwrap().0
}

#[test]
fn same_seed_same_decisions_bit_for_bit() {
    let a = train(9);
    let b = train(9);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.safetensors");
    a.save(&path).unwrap();
    let c = Model::load(&path).unwrap();
    // tau at the median UCB, so that both actors occur
    let probe = BaggerGate {
        tau: f64::INFINITY,
        k: 2.0,
        seed: 4,
    };
    let steps: Vec<Vec<f64>> = (0..400).map(|i| state(11, i)).collect();
    let decide = |g: &BaggerGate, m: &Model| {
        steps
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let nov = m.novice.act(s);
                g.decide(
                    Some(m),
                    &StepInput {
                        episode: 2,
                        step: i as u32,
                        state: s,
                        novice: Some(&nov),
                        expert_available: true,
                    },
                )
            })
            .collect::<Vec<_>>()
    };
    let mut ucb: Vec<f64> = decide(&probe, &a).iter().map(|d| d.ucb).collect();
    ucb.sort_by(|x, y| x.total_cmp(y));
    let gate = BaggerGate {
        tau: ucb[ucb.len() / 2],
        ..probe
    };
    let da = decide(&gate, &a);
    let novice = da.iter().filter(|d| d.actor == Actor::Novice).count();
    assert!(novice > 50 && novice < 350, "{novice} novice steps of 400");
    for (name, m) in [("second training", &b), ("model file", &c)] {
        let dm = decide(&gate, m);
        for (i, (x, y)) in da.iter().zip(&dm).enumerate() {
            assert!(
                x.actor == y.actor
                    && x.mu.to_bits() == y.mu.to_bits()
                    && x.sigma.to_bits() == y.sigma.to_bits()
                    && x.ucb.to_bits() == y.ucb.to_bits(),
                "{name}, step {i}: {x:?} vs {y:?}"
            );
        }
    }
    // a different run seed draws other masks
    let other = BaggerGate { seed: 5, ..gate };
    let dother = decide(&other, &a);
    assert!(da.iter().zip(&dother).any(|(x, y)| x.mu != y.mu));
}
