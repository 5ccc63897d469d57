//! Command authentication for peers that cannot do DDS Security (issue 11): the arbiter tags
//! each `command` with an HMAC-SHA256 under a key shared with the robot side, which applies
//! only commands whose tag verifies (sim_bridge/sim_bridge/command_mac.py is the other half).
//!
//! rclpy (the PyPI wheels) neither joins a secure DDS domain nor tells a subscriber which
//! writer sent a sample, so the robot cannot pin `command` to the arbiter's writer; a tag it
//! can check is the strongest option left. The key is a file of 64 hex digits
//! (`KEYSTORE/private/command_mac.key`, made by `bagger security create-keystore`), named by
//! `BAGGER_COMMAND_KEY` for both processes.
//!
//! The tag covers the episode, step, model version, data and the frame, and goes at the end
//! of `header.frame_id` as `#mac=<64 hex>`. A replayed command verifies only for the step it
//! was made for (where it is the arbiter's own command); across runs with the same key,
//! episode and step numbers repeat, so make a key per run (demo.sh --secure does).

use std::path::Path;

use openssl::hash::MessageDigest;
use openssl::pkey::{PKey, Private};
use openssl::sign::Signer;

use super::SecurityError;
use crate::msgs::Command;

/// The environment variable naming the key file.
pub const KEY_ENV: &str = "BAGGER_COMMAND_KEY";
/// What separates the frame from the tag in `header.frame_id`.
pub const TAG_MARK: &str = "#mac=";

/// An HMAC-SHA256 key for commands.
pub struct CommandMac {
    key: PKey<Private>,
}

impl std::fmt::Debug for CommandMac {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("CommandMac(..)")
    }
}

/// A new key file's text: 32 random bytes as hex.
pub fn new_key_text() -> Result<String, SecurityError> {
    let mut k = [0u8; 32];
    openssl::rand::rand_bytes(&mut k)?;
    Ok(k.iter().map(|b| format!("{b:02x}")).collect::<String>() + "\n")
}

fn unhex(s: &str) -> Option<Vec<u8>> {
    let s = s.trim();
    if !s.len().is_multiple_of(2) || s.len() < 32 {
        return None;
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(s.get(i..i + 2)?, 16).ok())
        .collect()
}

/// The bytes the tag covers (sim_bridge's command_mac.py builds the same).
pub fn mac_input(c: &Command, frame: &str) -> Vec<u8> {
    let mut b = Vec::with_capacity(40 + 8 * c.data.len() + frame.len());
    b.extend_from_slice(b"bagger-command-v1\0");
    b.extend_from_slice(&c.episode.to_le_bytes());
    b.extend_from_slice(&c.step.to_le_bytes());
    b.extend_from_slice(&c.model_version.to_le_bytes());
    b.extend_from_slice(&(c.data.len() as u64).to_le_bytes());
    for x in &c.data {
        b.extend_from_slice(&x.to_le_bytes());
    }
    b.extend_from_slice(frame.as_bytes());
    b
}

impl CommandMac {
    pub fn from_key(bytes: &[u8]) -> Result<CommandMac, SecurityError> {
        Ok(CommandMac {
            key: PKey::hmac(bytes)?,
        })
    }

    /// From a key file (hex, at least 16 bytes).
    pub fn from_file(path: &Path) -> Result<CommandMac, SecurityError> {
        let text = std::fs::read_to_string(path).map_err(|e| SecurityError::io(path, e))?;
        let key = unhex(&text)
            .ok_or_else(|| SecurityError::io(path, "not a key (at least 32 hex digits)"))?;
        CommandMac::from_key(&key)
    }

    /// The key `BAGGER_COMMAND_KEY` names, or `None` when it is unset or empty.
    pub fn from_env() -> Result<Option<CommandMac>, SecurityError> {
        match std::env::var_os(KEY_ENV) {
            Some(p) if !p.is_empty() => CommandMac::from_file(Path::new(&p)).map(Some),
            _ => Ok(None),
        }
    }

    /// The tag of `c` with frame `frame`, as hex.
    pub fn tag(&self, c: &Command, frame: &str) -> Result<String, SecurityError> {
        let mut s = Signer::new(MessageDigest::sha256(), &self.key)?;
        s.update(&mac_input(c, frame))?;
        Ok(s.sign_to_vec()?
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect())
    }

    /// Appends the tag to `c.header.frame_id`.
    pub fn sign(&self, c: &mut Command) -> Result<(), SecurityError> {
        let t = self.tag(c, &c.header.frame_id)?;
        c.header.frame_id.push_str(TAG_MARK);
        c.header.frame_id.push_str(&t);
        Ok(())
    }

    /// Whether `c` carries a valid tag (for tests and Rust peers).
    pub fn verify(&self, c: &Command) -> bool {
        let Some((frame, tag)) = c.header.frame_id.rsplit_once(TAG_MARK) else {
            return false;
        };
        match self.tag(c, frame) {
            // memcmp::eq panics on different lengths: compare them first.
            Ok(t) => t.len() == tag.len() && openssl::memcmp::eq(t.as_bytes(), tag.as_bytes()),
            Err(_) => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_verify_and_any_change_breaks_them() {
        let m = CommandMac::from_key(&[7u8; 32]).unwrap();
        let mut c = Command {
            episode: 3,
            step: 41,
            model_version: 2,
            data: vec![0.25, -1.0],
            ..Command::default()
        };
        c.header.frame_id = "sim".into();
        m.sign(&mut c).unwrap();
        assert!(c.header.frame_id.starts_with("sim#mac="));
        assert!(m.verify(&c));
        let mut other = c.clone();
        other.step = 42;
        assert!(!m.verify(&other), "replayed for another step");
        let mut other = c.clone();
        other.data[1] = 1.0;
        assert!(!m.verify(&other));
        let mut unsigned = c.clone();
        unsigned.header.frame_id = "sim".into();
        assert!(!m.verify(&unsigned));
        let mut short = c.clone();
        short.header.frame_id = "sim#mac=00".into();
        assert!(!m.verify(&short), "a short tag is refused, not a panic");
        assert!(!CommandMac::from_key(&[8u8; 32]).unwrap().verify(&c));
        // The tag of a known input (command_mac.py's test checks the same value).
        let k = CommandMac::from_key(b"0123456789abcdef0123456789abcdef").unwrap();
        let c = Command {
            episode: 1,
            step: 2,
            model_version: 3,
            data: vec![0.5],
            ..Command::default()
        };
        assert_eq!(
            k.tag(&c, "").unwrap(),
            known_tag(),
            "the Python side must compute the same tag"
        );
    }

    fn known_tag() -> String {
        // HMAC-SHA256(key, mac_input) computed independently with Python's hmac module.
        std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/python_support/command_mac_vector.txt"
        ))
        .unwrap()
        .trim()
        .to_owned()
    }

    #[test]
    fn key_files_are_hex() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("k");
        std::fs::write(&p, new_key_text().unwrap()).unwrap();
        CommandMac::from_file(&p).unwrap();
        std::fs::write(&p, "zz").unwrap();
        assert!(CommandMac::from_file(&p)
            .unwrap_err()
            .to_string()
            .contains("not a key"));
    }
}
