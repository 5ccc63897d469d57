# The fleet learner's model (topic /fleet/model, latched): every robot's arbiter swaps it in at
# its next episode boundary (lockstep) or when it arrives (real time).
std_msgs/Header header
uint64 model_version
# The lockstep round it was trained after (-1: not a round's, e.g. a real-time retrain).
int64 round
# |D| it was trained on (the fleet's).
uint64 dataset_size
# The k to gate with: the calibrated k, or NaN to keep the arbiter's own.
float64 k
# Encoding of `model`: "bagger-model-v1" (core::model::Model::to_bytes: novice + psi).
string format
uint8[] model
