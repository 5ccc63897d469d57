# What the robot senses at control step `step` of episode `episode`.
std_msgs/Header header
uint32 episode
uint32 step
float64[] data
