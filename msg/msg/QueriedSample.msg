# One query: the expert's action in a state where the gate did not trust the novice.
# The arbiter records these to MCAP; they are the aggregated training set D.
std_msgs/Header header
uint32 episode
uint32 step
# The model version that gated this step.
uint64 model_version
float64[] observation
float64[] expert_action
# Empty when the novice sent no valid command for this step.
float64[] novice_action
float64 mu
float64 sigma
