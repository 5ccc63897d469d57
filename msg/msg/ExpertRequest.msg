# The arbiter asks the expert for its action in one state (expert_mode: on_demand). The expert
# answers with a bagger_msgs/Command on `expert/command` carrying the same (episode, step).
# Sent only where the gate needs the expert (a query, or a label the gate's training needs).
std_msgs/Header header
uint32 episode
uint32 step
# The state the arbiter gates on: Observation.data, or the vector it built from a standard
# state message (sensor_msgs/JointState, std_msgs/Float64MultiArray).
float64[] data
# Why the expert is asked: "query" (its action goes to the robot) or "label" (training only).
string reason
# For an expert allocator shared by a fleet (issue 15), from the gate's decision inputs:
# the robot's name (its arbiter's robot_name parameter), the upper confidence bound
# mu + k sigma and the bound tau (ucb - tau is BAgger's margin), sigma, risk (SafeDAgger's
# P(unsafe); NaN when unknown), and constraint (the state violates a constraint: NaN or
# outside its limits, or flagged unsafe; false when unknown).
string robot
float64 ucb
float64 tau
float64 sigma
float64 risk
bool constraint
