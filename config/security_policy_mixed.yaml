# config/security_policy.yaml for a graph with peers that cannot do DDS Security: the rclpy sim
# and expert (the PyPI wheels' Fast DDS has no security plugins). demo.sh --secure uses it.
# The governance lets unauthenticated participants join and talk on `open_topics` only; every
# other topic and every service (the arbiter's parameter services among them) keeps DDS
# Security: authentication, access control by these grants, encryption. The open topics are
# guarded by the second line instead: publisher pinning in the arbiter (observation, episode,
# expert/command) and the command tag the sim checks (command). See README "Security".

open_topics: [observation, episode, command, expert/command, decision, arbiter/status,
              expert/request, arbiter/handover, /diagnostics, /rosout, /parameter_events]

common:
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
    serve: ["/bagger_arbiter/*"]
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
    subscribe: [arbiter/status, decision, /diagnostics]
    call: ["/bagger_arbiter/*"]
