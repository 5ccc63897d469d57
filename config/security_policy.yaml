# Who may publish, subscribe and call what on the bagger DDS domain (issue 11): least privilege.
# `bagger security create-enclave KEYSTORE /ENCLAVE --policy config/security_policy.yaml` turns
# one entry into that enclave's signed permissions.p7s (src/security/policy.rs has the format).
# Topic names are ROS names; relative ones resolve against "/". Everything not listed is denied.

common:
  # The ROS graph's own topics, for every node (ros_discovery_info is always granted).
  publish: [/rosout, /parameter_events]
  subscribe: [/parameter_events, /clock]

enclaves:
  /bagger_arbiter:
    publish: [command, decision, queries, arbiter/status, novice/policy, expert/request,
              arbiter/handover, /diagnostics,
              /forward_effort_controller/commands,   # io standard (config/ros2_control_example.yaml)
              /fleet/queries, /fleet/progress]       # learner:=fleet (issue 15)
    subscribe: [observation, episode, novice/command, expert/command,
                /joint_states, novice/commands, expert/commands, episode_return,   # io standard
                expert/deferred,                     # the fleet's allocator (issue 15)
                /fleet/ack, /fleet/model]            # learner:=fleet
    serve: ["/bagger_arbiter/*"]   # its parameter services answer the operator only
  /bagger_learner:
    # The fleet's learner (issue 15): the queries of every robot in, one model out.
    publish: [/fleet/model, /fleet/ack, /diagnostics]
    subscribe: [/fleet/queries, /fleet/progress]
  /bagger_novice:
    publish: [novice/command]
    subscribe: [observation, novice/policy]
    serve: ["/bagger_novice/*"]
  /bagger_expert:
    publish: [expert/command]
    subscribe: [observation, expert/request, arbiter/handover]
  /bagger_sim:
    publish: [observation, episode]
    subscribe: [command, decision, arbiter/status]
  /bagger_operator:
    # Changes tau and k at run time (when the arbiter's allow_runtime_params is true), reads status.
    subscribe: [arbiter/status, decision, /diagnostics]
    call: ["/bagger_arbiter/*"]
