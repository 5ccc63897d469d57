//! Per-feature affine standardisation `(x - mean) / scale`, fitted on data and stored beside
//! what it normalises for (the networks' inputs and outputs, the GPs' inputs).

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::tensors::{TensorError, TensorReader, TensorWriter};

/// Per-feature affine standardisation `(x - mean) / scale`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Standardizer {
    pub mean: Vec<f64>,
    pub scale: Vec<f64>,
}

impl Standardizer {
    pub fn identity(dim: usize) -> Self {
        Standardizer {
            mean: vec![0.0; dim],
            scale: vec![1.0; dim],
        }
    }

    /// Mean and (population) std of each row of `x` (features x samples); a std below 1e-12
    /// becomes 1.
    pub fn fit(x: &DMatrix<f64>) -> Self {
        let n = x.ncols().max(1) as f64;
        let mut mean = vec![0.0; x.nrows()];
        let mut scale = vec![0.0; x.nrows()];
        for c in x.column_iter() {
            for (m, v) in mean.iter_mut().zip(c.iter()) {
                *m += v;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        for c in x.column_iter() {
            for ((s, v), m) in scale.iter_mut().zip(c.iter()).zip(&mean) {
                *s += (v - m) * (v - m);
            }
        }
        for s in scale.iter_mut() {
            *s = (*s / n).sqrt();
            if s.is_nan() || *s <= 1e-12 {
                *s = 1.0;
            }
        }
        Standardizer { mean, scale }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    #[inline]
    pub fn apply(&self, x: &[f64], out: &mut [f64]) {
        for i in 0..self.mean.len() {
            out[i] = (x[i] - self.mean[i]) / self.scale[i];
        }
    }

    #[inline]
    pub fn invert(&self, z: &[f64], out: &mut [f64]) {
        for i in 0..self.mean.len() {
            out[i] = z[i] * self.scale[i] + self.mean[i];
        }
    }

    /// Standardises every column of `x`.
    pub fn apply_matrix(&self, x: &DMatrix<f64>) -> DMatrix<f64> {
        let mut out = x.clone();
        for mut c in out.column_iter_mut() {
            for i in 0..self.mean.len() {
                c[i] = (c[i] - self.mean[i]) / self.scale[i];
            }
        }
        out
    }

    /// Writes the tensors `{name}_mean` and `{name}_scale`.
    pub(crate) fn write(&self, w: &mut TensorWriter, name: &str) {
        w.put_vec(&format!("{name}_mean"), &self.mean);
        w.put_vec(&format!("{name}_scale"), &self.scale);
    }

    /// Reads what [`Self::write`] wrote, `dim` features (the values are not checked).
    pub(crate) fn read(r: &TensorReader<'_>, name: &str, dim: usize) -> Result<Self, TensorError> {
        Ok(Standardizer {
            mean: r.vec(&format!("{name}_mean"), dim)?,
            scale: r.vec(&format!("{name}_scale"), dim)?,
        })
    }
}
