//! CDR as rosbag2 stores it: a 4-byte encapsulation header, then the body. The one CDR codec of
//! the crate: the recorder, the resume path and replay all decode through [`decode`].

use byteorder::{BigEndian, LittleEndian};
use serde::{de::DeserializeOwned, Serialize};

/// Encapsulation header for plain CDR, little endian (what Fast DDS and rosbag2 write).
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A fault in one CDR payload.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    #[error("payload of {0} bytes is shorter than the 4-byte encapsulation header")]
    Short(usize),
    /// ROS 2 messages are plain CDR; parameter-list CDR (0x0002/0x0003) and XCDR2 are refused
    /// rather than read as plain CDR.
    #[error("unsupported CDR encapsulation {0:#04x}{1:02x} (plain CDR 0x0000/0x0001 only)")]
    Encapsulation(u8, u8),
    #[error("{0}")]
    Body(String),
    #[error("encoding: {0}")]
    Encode(String),
}

/// Serialises a message with the encapsulation header.
pub fn encode<M: Serialize>(msg: &M) -> Result<Vec<u8>, CdrError> {
    let body = cdr_encoding::to_vec::<_, LittleEndian>(msg)
        .map_err(|e| CdrError::Encode(e.to_string()))?;
    let mut out = Vec::with_capacity(body.len() + 4);
    out.extend_from_slice(&CDR_LE_HEADER);
    out.extend_from_slice(&body);
    Ok(out)
}

/// Parses a message with its encapsulation header: plain CDR, `00 00` big endian or `00 01`
/// little endian (the options bytes are ignored).
pub fn decode<M: DeserializeOwned>(bytes: &[u8]) -> Result<M, CdrError> {
    if bytes.len() < 4 {
        return Err(CdrError::Short(bytes.len()));
    }
    let body = &bytes[4..];
    let r = match (bytes[0], bytes[1]) {
        (0x00, 0x00) => cdr_encoding::from_bytes::<M, BigEndian>(body),
        (0x00, 0x01) => cdr_encoding::from_bytes::<M, LittleEndian>(body),
        (a, b) => return Err(CdrError::Encapsulation(a, b)),
    };
    r.map(|(m, _)| m).map_err(|e| CdrError::Body(e.to_string()))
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
        assert_eq!(decode::<QueriedSample>(&b[..3]), Err(CdrError::Short(3)));
        assert!(matches!(
            decode::<QueriedSample>(&b[..20]),
            Err(CdrError::Body(_))
        ));
        // Big endian reads back too; parameter-list CDR is refused, not misread.
        let mut be = vec![0x00, 0x00, 0x00, 0x00];
        be.extend(cdr_encoding::to_vec::<_, BigEndian>(&q).unwrap());
        assert_eq!(decode::<QueriedSample>(&be).unwrap(), q);
        let mut pl = b.clone();
        pl[1] = 0x03;
        assert_eq!(
            decode::<QueriedSample>(&pl),
            Err(CdrError::Encapsulation(0x00, 0x03))
        );
    }
}
