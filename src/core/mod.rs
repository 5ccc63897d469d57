//! The algorithm core (BAgger): no ROS types in here.
