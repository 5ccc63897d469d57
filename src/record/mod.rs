//! ROS 2 MCAP recording of queries and decisions, and reading them back.
