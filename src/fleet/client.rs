//! The arbiter fleet client.
