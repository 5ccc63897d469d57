//! The per-step arbitration logic, independent of DDS.
