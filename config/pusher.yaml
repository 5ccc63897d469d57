# bagger parameters for MuJoCo Pusher (Gymnasium Pusher-v5, a 7-DoF arm pushing a cylinder to a
# goal). Observation: 23 numbers (arm qpos[:7], qvel[:7], fingertip, object and goal positions);
# expert: sim_bridge's Jacobian controller (experts/pusher_jacobian.py).
# Measured in the loop (docs/RESULTS.md, "Pusher"): with these settings BAgger (and with the
# prior) runs 5 seeds x 50 episodes with the expert's reward and no more unsafe episodes than
# the expert alone (8 of 250), giving the arm to the expert on 95-99.9% of the steps (the novice
# cannot imitate this expert); tau 1.0 / 2.0 (prior std 0.8 / 1.6) let the novice act on 4% /
# 13% of the steps of 20 episodes with 2 / 4 unsafe episodes against the expert's 1.
/**/bagger_arbiter:
  ros__parameters:
    gate: bagger
    predictor: mc_dropout
    # Reacher's 0.15 is for 2 torques in [-1, 1]; here 7 torques in [-2, 2]: twice the range,
    # and the discrepancy summed over 7 instead of 2 joints (0.15 x 2 x sqrt(7 / 2) = 0.56).
    tau: 0.5
    k: 2.0
    k_mode: fixed            # or calibrated: split-conformal k after each retrain
    target_miss_rate: 0.05   # calibrated mode only
    mc_samples: 32
    mode: lockstep
    obs_dim: 23
    act_dim: 7
    # The actuators' ctrlrange in pusher_v5.xml.
    action_low: [-2.0, -2.0, -2.0, -2.0, -2.0, -2.0, -2.0]
    action_high: [2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0]
    novice_hidden: [32, 32]
    novice_timeout_ms: 20.0
    expert_timeout_ms: 500.0
    # Torque-controlled (and no gravity in the model): zero torque is the safe command.
    fallback: zero
    # mode realtime only: the latest a step's command goes out after its observation.
    # Pusher steps at 20 Hz (50 ms period: 5 physics steps of 10 ms); the rest of the period
    # is for the transit back to the robot.
    step_deadline_ms: 40.0
    # An observation more steps than this past its episode's last one is refused as a glitch.
    step_window: 1000
    # Beyond the paper: a state far from D is unsafe (src/core/novelty.rs). The prior must
    # exceed tau / k = 0.25 to hand a novel state to the expert; the length scale is Reacher's
    # 1.0 grown with the distance between standardised points (sqrt(23 / 10) = 1.5).
    novelty_std: 0.4
    novelty_length: 1.5
    seed: 0
    min_samples: 10
    record_decisions: false
/**/bagger_novice:
  ros__parameters:
    obs_dim: 23
