# The arbiter's state, published latched (transient local) after every change of model.
std_msgs/Header header
uint64 model_version
# The last episode whose END the arbiter has processed (retrained or not); -1 before any.
# In lockstep mode the simulator waits for this before it starts the next episode.
int64 last_episode_processed
uint64 dataset_size
uint64 queries_total
float64 last_retrain_s
string gate
string predictor
bool recording_ok
# Expert labels the gate wanted but that could not be recorded (disk full, read-only): not
# acknowledged as queries and not added to D, so the bag and D agree. Since the node started.
uint64 labels_unrecorded
# Observations refused (duplicate, stale, implausible step, unknown episode), since the node started.
uint64 observations_refused
