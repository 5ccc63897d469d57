//! The DDS wrapper of the fleet learner (see below).
