//! The ROS 2 layer: node wiring, names and remapping, parameters, diagnostics.
