# Who acted at one control step, and why.
uint8 SOURCE_NOVICE=0
uint8 SOURCE_EXPERT=1
uint8 SOURCE_FALLBACK=2
# No command was sent for this observation: it was refused (reason obs_rejected_*).
uint8 SOURCE_REFUSED=3

std_msgs/Header header
uint32 episode
uint32 step
uint8 source
# The error predictor's estimate of ||novice - expert|| in this state, and the gate's bound.
float64 mu
float64 sigma
float64 ucb
float64 tau
# Machine-readable reason, e.g. "ucb_within_tau", "ucb_above_tau", "novice_stale".
string reason
# True when the expert's action in this state was added to the training set D (a query);
# a query is on disk before the Decision that acknowledges it is published.
bool query
uint64 model_version
