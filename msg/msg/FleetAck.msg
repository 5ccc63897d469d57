# The fleet learner's acknowledgement (topic /fleet/ack, latched): what is durable in its bag
# and how far its rounds are. Published after each durable batch, each round, and at 1 Hz.
std_msgs/Header header
# robots[i]'s highest seq durable in the learner's bag is acked_seq[i] (all lower ones too).
string[] robots
uint64[] acked_seq
# The last lockstep round whose retrain is finished or skipped; -1 before any.
int64 round_done
uint64 model_version
uint64 dataset_size
