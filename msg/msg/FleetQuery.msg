# One query of a fleet robot, for the fleet's learner (topic /fleet/queries). Published by the
# robot's arbiter (learner:=fleet) after the query is durable in its own bag; resent until the
# learner's FleetAck covers its seq. The learner drops duplicates by (robot, seq).
std_msgs/Header header
# The robot's name, e.g. "robot_0".
string robot
# 1, 2, ... per robot, without gaps; resumes from the arbiter's bag.
uint64 seq
QueriedSample sample
