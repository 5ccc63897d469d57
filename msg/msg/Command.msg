# An action for control step `step` of episode `episode`, stamped with the step it answers.
# model_version: the novice policy version that produced it (0 for the expert and for
# controllers that are not versioned).
std_msgs/Header header
uint32 episode
uint32 step
uint64 model_version
float64[] data
