# Who is in control of the robot, and why; published on `arbiter/handover` (reliable,
# transient local, depth 1) whenever it changes, so that a supervisor UI or a sound can ask a
# person for help and a late joiner sees the current state.
uint8 IN_CONTROL_NOVICE=0
uint8 IN_CONTROL_EXPERT=1
# The safe command (fallback): expert pending or absent, lock set, inputs stale.
uint8 IN_CONTROL_SAFE=2

std_msgs/Header header
uint32 episode
uint32 step
uint8 in_control
# Machine-readable, as Decision.reason: e.g. "ucb_within_tau", "ucb_above_tau",
# "expert_pending", "lock", "lock_silent", "novice_stale".
string reason
float64 ucb
float64 tau
