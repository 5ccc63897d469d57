# bagger parameters for MuJoCo Hopper (paper settings: novice MLP 2x32, psi = GP, tau 0.5).
# Observation: Gymnasium Hopper-v5 (11 numbers); expert: the shipped ARS linear policy.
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
    expert_timeout_ms: 500.0
    # Torque-controlled: zero torque is the safe command when no valid one arrives in time
    # (hold would re-send the last torque). safe_command: [..] with fallback: safe_command
    # sends a fixed command instead.
    fallback: zero
    # mode realtime only: the latest a step's command goes out after its observation.
    # Hopper steps at 125 Hz (8 ms period); the rest of the period is for the transit back to the robot.
    step_deadline_ms: 6.0
    # An observation more steps than this past its episode's last one is refused as a glitch.
    step_window: 1000
    # The GP in the loop: exact up to 300 samples, then sparse (256 inducing points) with
    # hyperparameters fitted on 300 of them: about 0.5 s per retrain at 8000 samples.
    gp_exact_max: 300
    gp_inducing: 256
    gp_hyper_subset: 300
    gp_restarts: 0
    gp_max_iter: 100
    # SafeDAgger's label bound, as on Reacher equal to tau.
    tau_safe: 0.5
    # Beyond the paper: a state far from D is unsafe (src/core/novelty.rs). The prior must
    # exceed tau / k = 0.25 to hand a novel state to the expert at all. 5 seeds x 30 episodes
    # (docs/RESULTS.md): std 1.0 gave 96.6k of the expert's 97.2k with 28.9% of DAgger's
    # queries and 1 fall in 150 episodes; std 0.5 gave 94.5k, 11.8% and 7 falls; 0 (the
    # paper's gate) 31.3k and 138 falls. Length 0.5: with 1.0 the novice fell in 4 of 8
    # episodes of seed 0, with 0.5 in none.
    novelty_std: 1.0
    novelty_length: 0.5
    seed: 0
    min_samples: 10
    record_decisions: false
/**/bagger_novice:
  ros__parameters:
    obs_dim: 11
