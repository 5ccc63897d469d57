//! Offline replay of MCAP bags through a gate; tau calibration.
