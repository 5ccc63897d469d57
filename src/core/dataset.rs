//! The aggregated data set D: append-only (state, expert action) pairs.
//!
//! Storage is shared behind an `Arc`, so cloning a data set for a background retrain is O(1);
//! the first push after a clone copies the rows once (copy on write).

use std::sync::Arc;

/// Errors of [`Dataset::push`].
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DataError {
    #[error("state has length {got}, expected {expected}")]
    StateLength { expected: usize, got: usize },
    #[error("action has length {got}, expected {expected}")]
    ActionLength { expected: usize, got: usize },
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    #[error("dimensions must be positive (obs {obs_dim}, act {act_dim})")]
    ZeroDim { obs_dim: usize, act_dim: usize },
}

/// Append-only (state, action) pairs, stored row by row.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    obs_dim: usize,
    act_dim: usize,
    states: Arc<Vec<f64>>,
    actions: Arc<Vec<f64>>,
}

impl Dataset {
    /// An empty data set. Panics if a dimension is zero (a programming error, not data).
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        assert!(
            obs_dim > 0 && act_dim > 0,
            "Dataset dimensions must be positive"
        );
        Dataset {
            obs_dim,
            act_dim,
            states: Arc::default(),
            actions: Arc::default(),
        }
    }

    /// Like [`Dataset::new`] but returns an error on a zero dimension.
    pub fn try_new(obs_dim: usize, act_dim: usize) -> Result<Self, DataError> {
        if obs_dim == 0 || act_dim == 0 {
            return Err(DataError::ZeroDim { obs_dim, act_dim });
        }
        Ok(Self::new(obs_dim, act_dim))
    }

    /// Appends one pair; rejects a wrong length or a non-finite value (and then changes nothing).
    pub fn push(&mut self, state: &[f64], action: &[f64]) -> Result<(), DataError> {
        if state.len() != self.obs_dim {
            return Err(DataError::StateLength {
                expected: self.obs_dim,
                got: state.len(),
            });
        }
        if action.len() != self.act_dim {
            return Err(DataError::ActionLength {
                expected: self.act_dim,
                got: action.len(),
            });
        }
        if !state.iter().all(|v| v.is_finite()) {
            return Err(DataError::NonFinite("state"));
        }
        if !action.iter().all(|v| v.is_finite()) {
            return Err(DataError::NonFinite("action"));
        }
        Arc::make_mut(&mut self.states).extend_from_slice(state);
        Arc::make_mut(&mut self.actions).extend_from_slice(action);
        Ok(())
    }

    /// Number of pairs.
    pub fn len(&self) -> usize {
        self.states.len() / self.obs_dim
    }

    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// State `i` (panics if out of range, like slice indexing).
    pub fn state(&self, i: usize) -> &[f64] {
        &self.states[i * self.obs_dim..(i + 1) * self.obs_dim]
    }

    /// Action `i` (panics if out of range).
    pub fn action(&self, i: usize) -> &[f64] {
        &self.actions[i * self.act_dim..(i + 1) * self.act_dim]
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// All states, row-major (`len() * obs_dim()` values). As a column-major matrix this is
    /// `obs_dim x len`: one sample per column, the layout the networks use.
    pub fn states_flat(&self) -> &[f64] {
        &self.states
    }

    /// All actions, row-major (`len() * act_dim()` values).
    pub fn actions_flat(&self) -> &[f64] {
        &self.actions
    }

    /// The states as an `obs_dim x len` matrix (one sample per column).
    pub fn states_matrix(&self) -> nalgebra::DMatrix<f64> {
        nalgebra::DMatrix::from_column_slice(self.obs_dim, self.len(), &self.states)
    }

    /// The actions as an `act_dim x len` matrix (one sample per column).
    pub fn actions_matrix(&self) -> nalgebra::DMatrix<f64> {
        nalgebra::DMatrix::from_column_slice(self.act_dim, self.len(), &self.actions)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn push_validates_and_clone_is_independent() {
        let mut d = Dataset::new(2, 1);
        d.push(&[1.0, 2.0], &[3.0]).unwrap();
        assert_eq!(
            d.push(&[1.0], &[3.0]),
            Err(DataError::StateLength {
                expected: 2,
                got: 1
            })
        );
        assert_eq!(
            d.push(&[1.0, 2.0], &[]),
            Err(DataError::ActionLength {
                expected: 1,
                got: 0
            })
        );
        assert_eq!(
            d.push(&[f64::NAN, 2.0], &[1.0]),
            Err(DataError::NonFinite("state"))
        );
        assert_eq!(
            d.push(&[0.0, 2.0], &[f64::INFINITY]),
            Err(DataError::NonFinite("action"))
        );
        assert_eq!(d.len(), 1);
        let snapshot = d.clone();
        d.push(&[4.0, 5.0], &[6.0]).unwrap();
        assert_eq!(snapshot.len(), 1);
        assert_eq!(d.len(), 2);
        assert_eq!(d.state(1), &[4.0, 5.0]);
        assert_eq!(d.action(1), &[6.0]);
        let m = d.states_matrix();
        assert_eq!(m[(1, 1)], 5.0);
        assert!(Dataset::try_new(0, 1).is_err());
    }
}
