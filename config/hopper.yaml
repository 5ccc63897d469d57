# bagger parameters for MuJoCo Hopper (paper settings: novice MLP 2x32, psi = GP, tau 0.5).
# The expert (sampling MPC) needs about 90 ms a step, hence the long expert timeout.
/**/bagger_arbiter:
  ros__parameters:
    gate: bagger
    predictor: gp
    tau: 0.5
    k: 2.0
    k_mode: fixed            # or calibrated: split-conformal k after each retrain
    target_miss_rate: 0.05   # calibrated mode only
    mc_samples: 32
    mode: lockstep
    obs_dim: 11
    act_dim: 3
    action_low: [-1.0, -1.0, -1.0]
    action_high: [1.0, 1.0, 1.0]
    novice_hidden: [32, 32]
    novice_timeout_ms: 20.0
    expert_timeout_ms: 1000.0
    fallback: hold
    seed: 0
    min_samples: 10
    record_decisions: false
/**/bagger_novice:
  ros__parameters:
    obs_dim: 11
