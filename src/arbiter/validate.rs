//! Checks of what arrives on the wire, before anything of it can reach the robot.

use crate::msgs::{Command, Observation};

/// Why an observation or a command was not used.
#[derive(Debug, Clone, PartialEq)]
pub enum Invalid {
    /// A NaN or an infinity among the numbers.
    NonFinite,
    /// Not the configured number of elements.
    WrongLength { got: usize, want: usize },
    /// An element outside `[low, high]` (commands only).
    OutOfBounds { index: usize, value: f64 },
    /// A novice command made with another policy version than the one gating the step.
    VersionMismatch { got: u64, want: u64 },
}

impl Invalid {
    /// The reason suffix used in decisions and counters (`novice_<this>`, `expert_<this>`).
    pub fn as_str(&self) -> &'static str {
        match self {
            Invalid::NonFinite => "nonfinite",
            Invalid::WrongLength { .. } => "wrong_length",
            Invalid::OutOfBounds { .. } => "out_of_bounds",
            Invalid::VersionMismatch { .. } => "version_mismatch",
        }
    }
}

/// Action bounds, one `[low, high]` per element.
#[derive(Debug, Clone, PartialEq)]
pub struct Bounds {
    pub low: Vec<f64>,
    pub high: Vec<f64>,
}

impl Bounds {
    pub fn dim(&self) -> usize {
        self.low.len()
    }

    /// `true` when every pair is finite-or-infinite numbers with `low <= high`.
    pub fn is_consistent(&self) -> bool {
        self.low.len() == self.high.len()
            && self
                .low
                .iter()
                .zip(&self.high)
                .all(|(l, h)| !l.is_nan() && !h.is_nan() && l <= h)
    }

    /// The zero action moved into the bounds (the `zero` fallback).
    pub fn zero(&self) -> Vec<f64> {
        self.low
            .iter()
            .zip(&self.high)
            .map(|(l, h)| 0f64.clamp(*l, *h))
            .collect()
    }
}

/// An action's numbers: length, finiteness, bounds (checked in that order).
pub fn check_action(data: &[f64], bounds: &Bounds) -> Result<(), Invalid> {
    if data.len() != bounds.dim() {
        return Err(Invalid::WrongLength {
            got: data.len(),
            want: bounds.dim(),
        });
    }
    if data.iter().any(|x| !x.is_finite()) {
        return Err(Invalid::NonFinite);
    }
    for (i, ((x, l), h)) in data.iter().zip(&bounds.low).zip(&bounds.high).enumerate() {
        if x < l || x > h {
            return Err(Invalid::OutOfBounds {
                index: i,
                value: *x,
            });
        }
    }
    Ok(())
}

/// A novice command: its action, and the policy version it was made with.
pub fn check_novice(cmd: &Command, bounds: &Bounds, gating_version: u64) -> Result<(), Invalid> {
    check_action(&cmd.data, bounds)?;
    if cmd.model_version != gating_version {
        return Err(Invalid::VersionMismatch {
            got: cmd.model_version,
            want: gating_version,
        });
    }
    Ok(())
}

/// An observation's numbers: length and finiteness.
pub fn check_observation(obs: &Observation, obs_dim: usize) -> Result<(), Invalid> {
    if obs.data.len() != obs_dim {
        return Err(Invalid::WrongLength {
            got: obs.data.len(),
            want: obs_dim,
        });
    }
    if obs.data.iter().any(|x| !x.is_finite()) {
        return Err(Invalid::NonFinite);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b() -> Bounds {
        Bounds {
            low: vec![-1.0, -0.5],
            high: vec![1.0, 0.5],
        }
    }

    #[test]
    fn actions() {
        assert_eq!(check_action(&[0.0, 0.5], &b()), Ok(()));
        assert_eq!(
            check_action(&[0.0], &b()),
            Err(Invalid::WrongLength { got: 1, want: 2 })
        );
        assert_eq!(
            check_action(&[f64::NAN, 0.0], &b()),
            Err(Invalid::NonFinite)
        );
        assert_eq!(
            check_action(&[0.0, f64::NEG_INFINITY], &b()),
            Err(Invalid::NonFinite)
        );
        assert_eq!(
            check_action(&[0.0, 0.51], &b()),
            Err(Invalid::OutOfBounds {
                index: 1,
                value: 0.51
            })
        );
        assert_eq!(
            check_action(&vec![0.0; 1 << 20], &b()),
            Err(Invalid::WrongLength {
                got: 1 << 20,
                want: 2
            })
        );
    }

    #[test]
    fn novice_version() {
        let c = Command {
            model_version: 3,
            data: vec![0.1, 0.1],
            ..Default::default()
        };
        assert_eq!(check_novice(&c, &b(), 3), Ok(()));
        assert_eq!(
            check_novice(&c, &b(), 4),
            Err(Invalid::VersionMismatch { got: 3, want: 4 })
        );
    }

    #[test]
    fn zero_fallback_respects_bounds() {
        let b = Bounds {
            low: vec![-1.0, 0.2],
            high: vec![1.0, 0.4],
        };
        assert_eq!(b.zero(), vec![0.0, 0.2]);
        assert!(b.is_consistent());
        assert!(!Bounds {
            low: vec![1.0],
            high: vec![0.0]
        }
        .is_consistent());
    }
}
