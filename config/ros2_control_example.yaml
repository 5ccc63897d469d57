# bagger next to a ros2_control robot (io: standard; README, "Next to ros2_control").
# The robot publishes /joint_states (sensor_msgs/JointState, as joint_state_broadcaster does) and
# takes effort commands as std_msgs/Float64MultiArray on /forward_effort_controller/commands (a
# forward_command_controller named forward_effort_controller). The arbiter is the only publisher
# on that topic: the novice and the expert publish on novice/commands and expert/commands.
# Shipped for MuJoCo Reacher (`python -m sim_bridge sim --io standard`, `demo.sh --io standard`):
# the state is its 4 MJCF joints' positions and velocities (8 numbers), the command 2 torques.
/**/bagger_arbiter:
  ros__parameters:
    io: standard
    state_type: joint_state
    state_topic: /joint_states
    state_joints: [joint0, joint1, target_x, target_y]
    state_fields: [position, velocity]
    command_type: float64_array
    novice_topic: novice/commands
    expert_topic: expert/commands
    command_topic: /forward_effort_controller/commands
    tick: state                 # or timer, at control_rate_hz
    control_rate_hz: 50.0
    state_timeout_ms: 100.0     # tick timer: an older state is stale
    lock_topic: ""              # e.g. /e_stop/lock (std_msgs/Bool): safe command while true or silent
    lock_timeout_ms: 500.0
    episode_return_topic: episode_return
    gate: bagger
    predictor: mc_dropout
    tau: 0.15
    k: 2.0
    mc_samples: 32
    mode: lockstep
    obs_dim: 8
    act_dim: 2
    action_low: [-1.0, -1.0]
    action_high: [1.0, 1.0]
    novice_hidden: [16, 16]
    novice_timeout_ms: 20.0
    expert_timeout_ms: 500.0
    fallback: zero              # zero torque: the safe command of a torque-controlled arm
    step_deadline_ms: 15.0
    novelty_std: 0.1
    novelty_length: 1.0
    seed: 0
    min_samples: 10
/**/bagger_novice:
  ros__parameters:
    io: standard
    obs_dim: 8
    state_type: joint_state
    state_topic: /joint_states
    state_joints: [joint0, joint1, target_x, target_y]
    state_fields: [position, velocity]
    command_type: float64_array
    novice_topic: novice/commands
