//! CDR as rosbag2 stores it: a 4-byte encapsulation header, then the body.

use byteorder::{BigEndian, LittleEndian};
use serde::{de::DeserializeOwned, Serialize};

use super::RecordError;

/// Encapsulation header for plain CDR, little endian (what Fast DDS and rosbag2 write).
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Serialises a message with the encapsulation header.
pub fn encode<M: Serialize>(msg: &M) -> Result<Vec<u8>, RecordError> {
    let body = cdr_encoding::to_vec::<_, LittleEndian>(msg)
        .map_err(|e| RecordError::Cdr(e.to_string()))?;
    let mut out = Vec::with_capacity(body.len() + 4);
    out.extend_from_slice(&CDR_LE_HEADER);
    out.extend_from_slice(&body);
    Ok(out)
}

/// Parses a message with its encapsulation header (CDR or PL_CDR, either byte order).
pub fn decode<M: DeserializeOwned>(bytes: &[u8]) -> Result<M, RecordError> {
    if bytes.len() < 4 {
        return Err(RecordError::Cdr(format!(
            "{} bytes, too short",
            bytes.len()
        )));
    }
    let body = &bytes[4..];
    let r = match bytes[1] {
        0x00 | 0x02 => cdr_encoding::from_bytes::<M, BigEndian>(body),
        0x01 | 0x03 => cdr_encoding::from_bytes::<M, LittleEndian>(body),
        other => {
            return Err(RecordError::Cdr(format!(
                "unknown encapsulation kind {other:#04x}"
            )))
        }
    };
    r.map(|(m, _)| m)
        .map_err(|e| RecordError::Cdr(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::{Header, QueriedSample, Time};

    #[test]
    fn round_trip_with_header() {
        let q = QueriedSample {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "x".into(),
            },
            episode: 3,
            step: 4,
            model_version: 5,
            observation: vec![0.5, -1.0],
            expert_action: vec![0.25],
            novice_action: vec![],
            mu: 0.1,
            sigma: 0.2,
        };
        let b = encode(&q).unwrap();
        assert_eq!(&b[..4], &CDR_LE_HEADER);
        assert_eq!(&b[4..8], &1i32.to_le_bytes());
        assert_eq!(decode::<QueriedSample>(&b).unwrap(), q);
        assert!(decode::<QueriedSample>(&b[..3]).is_err());
        assert!(decode::<QueriedSample>(&b[..20]).is_err());
    }
}
