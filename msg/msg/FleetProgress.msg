# A fleet robot's arbiter processed an episode END (topic /fleet/progress): the learner's
# lockstep round e is complete when every robot reported an episode >= e and every query seq
# up to its last_seq is durable in the learner's bag.
std_msgs/Header header
string robot
# The episode whose END the arbiter processed.
uint32 episode
# The robot's last query seq up to that END (0: none yet).
uint64 last_seq
float64 episode_return
uint32 length
uint32 queries
uint32 expert_steps
uint32 idle_steps
