# Episode boundaries, published by the simulator or the robot's supervisor.
uint8 START=0
uint8 END=1

std_msgs/Header header
uint8 kind
uint32 episode
# Set on END: the episode's return and number of control steps.
float64 episode_return
uint32 length
