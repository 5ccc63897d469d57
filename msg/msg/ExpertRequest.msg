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
