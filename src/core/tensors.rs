//! Reading and writing named f64 tensors in the safetensors format, with the architecture and
//! normalisation as JSON in the file's metadata. Matrices are stored row-major with shape
//! `[rows, cols]` (numpy's default order), vectors with shape `[len]`.

use std::collections::{BTreeMap, HashMap};

use nalgebra::{DMatrix, DVector};
use safetensors::{tensor::TensorView, Dtype, SafeTensors};

/// Errors of reading or writing a tensor file.
#[derive(Debug, thiserror::Error)]
pub enum TensorError {
    #[error("safetensors: {0}")]
    Format(#[from] safetensors::SafeTensorError),
    #[error("missing tensor {0}")]
    Missing(String),
    #[error("tensor {name}: {why}")]
    Bad { name: String, why: String },
    #[error("metadata: {0}")]
    Metadata(String),
    #[error("metadata JSON: {0}")]
    Json(#[from] serde_json::Error),
}

/// Collects tensors and metadata, then serialises them.
#[derive(Debug, Default)]
pub struct TensorWriter {
    tensors: BTreeMap<String, (Vec<usize>, Vec<u8>)>,
    metadata: HashMap<String, String>,
}

impl TensorWriter {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn put(&mut self, name: &str, shape: Vec<usize>, values: &[f64]) {
        let mut bytes = Vec::with_capacity(values.len() * 8);
        for v in values {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        self.tensors.insert(name.to_string(), (shape, bytes));
    }

    pub fn put_vec(&mut self, name: &str, v: &[f64]) {
        self.put(name, vec![v.len()], v);
    }

    pub fn put_matrix(&mut self, name: &str, m: &DMatrix<f64>) {
        let t = m.transpose(); // column-major of the transpose = row-major of m
        self.put(name, vec![m.nrows(), m.ncols()], t.as_slice());
    }

    pub fn meta(&mut self, key: &str, value: String) {
        self.metadata.insert(key.to_string(), value);
    }

    pub fn to_bytes(&self) -> Result<Vec<u8>, TensorError> {
        let mut views = Vec::with_capacity(self.tensors.len());
        for (name, (shape, bytes)) in &self.tensors {
            views.push((
                name.clone(),
                TensorView::new(Dtype::F64, shape.clone(), bytes)?,
            ));
        }
        let bytes = safetensors::serialize(views, Some(self.metadata.clone()))?;
        Ok(canonical_header(bytes))
    }
}

/// The same file with its JSON header's keys sorted: safetensors writes `__metadata__` from a
/// `HashMap`, so two identical models could differ in bytes. The header keeps its length (same
/// keys and values, compact JSON, padded with spaces as safetensors pads it).
fn canonical_header(mut bytes: Vec<u8>) -> Vec<u8> {
    let Some(len) = bytes
        .get(..8)
        .and_then(|b| <[u8; 8]>::try_from(b).ok())
        .map(|b| u64::from_le_bytes(b) as usize)
    else {
        return bytes;
    };
    let Some(header) = bytes.get(8..8 + len) else {
        return bytes;
    };
    // serde_json's Map is a BTreeMap: serialising a parsed Value sorts every object's keys.
    let Ok(value) = serde_json::from_slice::<serde_json::Value>(header) else {
        return bytes;
    };
    let Ok(mut sorted) = serde_json::to_vec(&value) else {
        return bytes;
    };
    if sorted.len() > len {
        return bytes;
    }
    sorted.resize(len, b' ');
    bytes[8..8 + len].copy_from_slice(&sorted);
    bytes
}

/// Reads tensors back with shape and value checks.
pub struct TensorReader<'a> {
    st: SafeTensors<'a>,
    metadata: HashMap<String, String>,
}

impl<'a> TensorReader<'a> {
    pub fn new(bytes: &'a [u8]) -> Result<Self, TensorError> {
        let st = SafeTensors::deserialize(bytes)?;
        let (_, md) = SafeTensors::read_metadata(bytes)?;
        let metadata = md.metadata().clone().unwrap_or_default();
        Ok(TensorReader { st, metadata })
    }

    pub fn meta(&self, key: &str) -> Result<&str, TensorError> {
        self.metadata
            .get(key)
            .map(|s| s.as_str())
            .ok_or_else(|| TensorError::Metadata(format!("missing key {key}")))
    }

    pub fn has(&self, name: &str) -> bool {
        self.st.tensor(name).is_ok()
    }

    /// The values and shape of tensor `name` (F64 only; every value must be finite).
    pub fn get(&self, name: &str) -> Result<(Vec<usize>, Vec<f64>), TensorError> {
        let t = self
            .st
            .tensor(name)
            .map_err(|_| TensorError::Missing(name.to_string()))?;
        if t.dtype() != Dtype::F64 {
            return Err(TensorError::Bad {
                name: name.into(),
                why: format!("dtype {:?}, expected F64", t.dtype()),
            });
        }
        let data = t.data();
        let values: Vec<f64> = data
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect();
        if !values.iter().all(|v| v.is_finite()) {
            return Err(TensorError::Bad {
                name: name.into(),
                why: "non-finite value".into(),
            });
        }
        Ok((t.shape().to_vec(), values))
    }

    pub fn vec(&self, name: &str, len: usize) -> Result<Vec<f64>, TensorError> {
        let (shape, v) = self.get(name)?;
        if shape != [len] {
            return Err(TensorError::Bad {
                name: name.into(),
                why: format!("shape {shape:?}, expected [{len}]"),
            });
        }
        Ok(v)
    }

    pub fn dvector(&self, name: &str, len: usize) -> Result<DVector<f64>, TensorError> {
        Ok(DVector::from_vec(self.vec(name, len)?))
    }

    pub fn matrix(
        &self,
        name: &str,
        rows: usize,
        cols: usize,
    ) -> Result<DMatrix<f64>, TensorError> {
        let (shape, v) = self.get(name)?;
        if shape != [rows, cols] {
            return Err(TensorError::Bad {
                name: name.into(),
                why: format!("shape {shape:?}, expected [{rows}, {cols}]"),
            });
        }
        Ok(DMatrix::from_row_slice(rows, cols, &v))
    }

    /// A matrix whose shape is read from the file; `cols` must match.
    pub fn matrix_any_rows(&self, name: &str, cols: usize) -> Result<DMatrix<f64>, TensorError> {
        let (shape, v) = self.get(name)?;
        if shape.len() != 2 || shape[1] != cols {
            return Err(TensorError::Bad {
                name: name.into(),
                why: format!("shape {shape:?}, expected [_, {cols}]"),
            });
        }
        Ok(DMatrix::from_row_slice(shape[0], cols, &v))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_checks() {
        let m = DMatrix::from_fn(2, 3, |i, j| (i * 10 + j) as f64 + 0.5);
        let mut w = TensorWriter::new();
        w.put_matrix("m", &m);
        w.put_vec("v", &[1.0, -2.0]);
        w.meta("k", "x".into());
        let bytes = w.to_bytes().unwrap();
        let r = TensorReader::new(&bytes).unwrap();
        assert_eq!(r.matrix("m", 2, 3).unwrap(), m);
        // stored row-major: element [0,1] is second
        assert_eq!(r.get("m").unwrap().1[1], m[(0, 1)]);
        assert_eq!(r.vec("v", 2).unwrap(), vec![1.0, -2.0]);
        assert!(r.vec("v", 3).is_err());
        assert!(r.matrix("nope", 1, 1).is_err());
        assert_eq!(r.meta("k").unwrap(), "x");
        assert!(TensorReader::new(&bytes[..bytes.len() - 3]).is_err());
        assert!(TensorReader::new(b"garbage").is_err());
    }
}
