# The expert allocator (bagger allocator, issue 15) cannot serve a robot's ExpertRequest now:
# no expert is free for it. Sent on `<robot>/expert/deferred`; the arbiter completes the step
# it waits on (episode, step) at once with its safe command (or the novice's, parameter
# deferred_action), Decision reason "expert_deferred", and counts it as an idle step.
std_msgs/Header header
uint32 episode
uint32 step
# Why: "no_expert_free".
string reason
