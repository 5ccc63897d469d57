# bagger parameters for MuJoCo Reacher (paper settings: psi MLP 2x16, dropout 0.2, M = 32, tau 0.15).
# Observation: Gymnasium Reacher-v5 (10 numbers; the paper's v2 had 11, with a constant z).
# The keys match the nodes in any namespace (-r __ns:=/robot1 included).
/**/bagger_arbiter:
  ros__parameters:
    gate: bagger
    predictor: mc_dropout
    tau: 0.15
    k: 2.0
    k_mode: fixed            # or calibrated: split-conformal k after each retrain
    target_miss_rate: 0.05   # calibrated mode only
    mc_samples: 32
    mode: lockstep
    obs_dim: 10
    act_dim: 2
    action_low: [-1.0, -1.0]
    action_high: [1.0, 1.0]
    novice_hidden: [16, 16]
    novice_timeout_ms: 20.0
    expert_timeout_ms: 500.0
    # Torque-controlled: zero torque is the safe command when no valid one arrives in time
    # (hold would re-send the last torque). safe_command: [..] with fallback: safe_command
    # sends a fixed command instead.
    fallback: zero
    # mode realtime only: the latest a step's command goes out after its observation.
    # Reacher steps at 50 Hz (20 ms period); the rest of the period is for the transit back to the robot.
    step_deadline_ms: 15.0
    # An observation more steps than this past its episode's last one is refused as a glitch.
    step_window: 1000
    # Beyond the paper: a state far from D is unsafe (src/core/novelty.rs). 0 gives the
    # paper's gate; measured on Reacher it cut the worst episode from -55.6 to -8.9.
    novelty_std: 0.1
    novelty_length: 1.0
    seed: 0
    min_samples: 10
    record_decisions: false
/**/bagger_novice:
  ros__parameters:
    obs_dim: 10
