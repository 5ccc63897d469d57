//! DDS Security for the bagger nodes (issue 11): the ROS 2 security environment, enclaves in a
//! `ros2 security` keystore, and (in [`keystore`], [`policy`]) a way to make both.
//!
//! rcl's rules, as this module applies them to a ros2-client node:
//!
//! | variable | meaning |
//! |---|---|
//! | `ROS_SECURITY_ENABLE` | `true` (exactly) turns security on; anything else leaves it off |
//! | `ROS_SECURITY_STRATEGY` | `Enforce`: no valid enclave is an error, the node does not start; anything else (Permissive): a warning, and the node runs unsecured |
//! | `ROS_SECURITY_KEYSTORE` | the keystore directory (`ros2 security create_keystore`) |
//! | `ROS_SECURITY_ENCLAVE_OVERRIDE` | the enclave, over `--enclave` |
//!
//! The enclave (`--ros-args --enclave /bagger_arbiter`, default `/`) is the directory
//! `$ROS_SECURITY_KEYSTORE/enclaves/<enclave>` holding [`ENCLAVE_FILES`].
//! Nothing here opens DDS: [`resolve`] decides, `ros::open_node` applies.

pub mod command_mac;
pub mod keystore;
pub mod policy;

use std::path::{Path, PathBuf};

use thiserror::Error;

/// The files of an enclave, as `ros2 security create_enclave` writes them and rustdds reads
/// them (`DomainParticipantSecurityConfigFiles::with_ros_default_names`).
pub const ENCLAVE_FILES: [&str; 6] = [
    "identity_ca.cert.pem",
    "cert.pem",
    "key.pem",
    "permissions_ca.cert.pem",
    "governance.p7s",
    "permissions.p7s",
];

/// Errors of the security layer.
#[derive(Debug, Error)]
pub enum SecurityError {
    #[error(
        "ROS_SECURITY_ENABLE=true and ROS_SECURITY_STRATEGY=Enforce, but {0}; refusing to start \
         unsecured (make one with `bagger security create-keystore` and `create-enclave`, or \
         unset ROS_SECURITY_ENABLE)"
    )]
    Enforced(String),
    #[error("invalid enclave name {0:?}: it must be absolute, like /bagger_arbiter")]
    BadEnclave(String),
    #[error("{path}: {what}")]
    Io { path: PathBuf, what: String },
    #[error("OpenSSL: {0}")]
    Ssl(#[from] openssl::error::ErrorStack),
    #[error("policy {path}: {what}")]
    Policy { path: PathBuf, what: String },
    #[error("{0}")]
    Keystore(String),
}

impl SecurityError {
    pub(crate) fn io(path: &Path, e: impl std::fmt::Display) -> SecurityError {
        SecurityError::Io {
            path: path.to_owned(),
            what: e.to_string(),
        }
    }
}

/// How a missing or broken enclave is handled when security is enabled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Strategy {
    Enforce,
    Permissive,
}

/// The ROS security variables, read once.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SecurityEnv {
    pub enable: bool,
    pub strategy: Strategy,
    pub keystore: Option<PathBuf>,
    pub enclave_override: Option<String>,
}

impl SecurityEnv {
    /// From the process environment.
    pub fn from_env() -> SecurityEnv {
        SecurityEnv::from_vars(|k| std::env::var(k).ok())
    }

    /// From any lookup (tests).
    pub fn from_vars(get: impl Fn(&str) -> Option<String>) -> SecurityEnv {
        let nonempty = |k: &str| get(k).filter(|v| !v.is_empty());
        SecurityEnv {
            // rcl: exactly "true".
            enable: get("ROS_SECURITY_ENABLE").as_deref() == Some("true"),
            // rcl: exactly "Enforce"; anything else is Permissive.
            strategy: if get("ROS_SECURITY_STRATEGY").as_deref() == Some("Enforce") {
                Strategy::Enforce
            } else {
                Strategy::Permissive
            },
            keystore: nonempty("ROS_SECURITY_KEYSTORE").map(PathBuf::from),
            enclave_override: nonempty("ROS_SECURITY_ENCLAVE_OVERRIDE"),
        }
    }
}

/// What a node does about security.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SecurityDecision {
    /// `ROS_SECURITY_ENABLE` is not `true`: plain DDS.
    Off,
    /// DDS Security with the files of this enclave directory.
    Secure { enclave: String, dir: PathBuf },
    /// Permissive and no valid enclave: plain DDS, with this warning logged.
    Unsecured { warning: String },
}

/// The enclave directory of `enclave` in `keystore`: `keystore/enclaves/<enclave>`.
pub fn enclave_dir(keystore: &Path, enclave: &str) -> Result<PathBuf, SecurityError> {
    let body = enclave
        .strip_prefix('/')
        .ok_or_else(|| SecurityError::BadEnclave(enclave.to_owned()))?;
    let mut dir = keystore.join("enclaves");
    for tok in body.split('/').filter(|t| !t.is_empty()) {
        if tok == "." || tok == ".." {
            return Err(SecurityError::BadEnclave(enclave.to_owned()));
        }
        dir.push(tok);
    }
    Ok(dir)
}

/// Checks that `dir` holds every file of [`ENCLAVE_FILES`], each a readable, non-empty file,
/// and that the certificates and key parse. `Err` says which one is wrong.
pub fn check_enclave_dir(dir: &Path) -> Result<(), String> {
    if !dir.is_dir() {
        return Err(format!(
            "the enclave directory {} does not exist",
            dir.display()
        ));
    }
    for f in ENCLAVE_FILES {
        let p = dir.join(f);
        let bytes = std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))?;
        if bytes.is_empty() {
            return Err(format!("{} is empty", p.display()));
        }
        let parsed = match f {
            "key.pem" => openssl::pkey::PKey::private_key_from_pem(&bytes).map(|_| ()),
            f if f.ends_with(".pem") => openssl::x509::X509::from_pem(&bytes).map(|_| ()),
            _ => Ok(()),
        };
        parsed.map_err(|e| format!("{}: not a PEM {}: {e}", p.display(), kind_of(f)))?;
    }
    Ok(())
}

fn kind_of(file: &str) -> &'static str {
    if file == "key.pem" {
        "private key"
    } else {
        "certificate"
    }
}

/// Decides how the node with enclave `enclave` (from `--enclave`, `None`: `/`) runs, by the
/// rules of the module's table.
pub fn resolve(
    env: &SecurityEnv,
    enclave: Option<&str>,
) -> Result<SecurityDecision, SecurityError> {
    if !env.enable {
        return Ok(SecurityDecision::Off);
    }
    let enclave = env
        .enclave_override
        .as_deref()
        .or(enclave)
        .unwrap_or("/")
        .to_owned();
    let problem = match &env.keystore {
        None => "ROS_SECURITY_KEYSTORE is not set".to_owned(),
        Some(ks) => {
            let dir = enclave_dir(ks, &enclave)?;
            match check_enclave_dir(&dir) {
                Ok(()) => return Ok(SecurityDecision::Secure { enclave, dir }),
                Err(e) => format!("enclave {enclave} is not usable: {e}"),
            }
        }
    };
    match env.strategy {
        Strategy::Enforce => Err(SecurityError::Enforced(problem)),
        Strategy::Permissive => Ok(SecurityDecision::Unsecured {
            warning: format!(
                "ROS_SECURITY_ENABLE=true (Permissive) but {problem}: running WITHOUT DDS Security"
            ),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn env(vars: &[(&str, &str)]) -> SecurityEnv {
        let m: HashMap<String, String> = vars
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        SecurityEnv::from_vars(|k| m.get(k).cloned())
    }

    #[test]
    fn reads_the_variables_as_rcl() {
        let e = env(&[]);
        assert!(!e.enable);
        assert_eq!(e.strategy, Strategy::Permissive);
        assert!(!env(&[("ROS_SECURITY_ENABLE", "True")]).enable);
        assert!(env(&[("ROS_SECURITY_ENABLE", "true")]).enable);
        assert_eq!(
            env(&[("ROS_SECURITY_STRATEGY", "Enforce")]).strategy,
            Strategy::Enforce
        );
        assert_eq!(
            env(&[("ROS_SECURITY_STRATEGY", "enforce")]).strategy,
            Strategy::Permissive
        );
        assert_eq!(env(&[("ROS_SECURITY_KEYSTORE", "")]).keystore, None);
    }

    #[test]
    fn enclave_dirs_follow_the_keystore_layout() {
        let ks = Path::new("/ks");
        assert_eq!(
            enclave_dir(ks, "/bagger_arbiter").unwrap(),
            Path::new("/ks/enclaves/bagger_arbiter")
        );
        assert_eq!(
            enclave_dir(ks, "/robot1/arb").unwrap(),
            Path::new("/ks/enclaves/robot1/arb")
        );
        assert_eq!(enclave_dir(ks, "/").unwrap(), Path::new("/ks/enclaves"));
        assert!(enclave_dir(ks, "relative").is_err());
        assert!(enclave_dir(ks, "/../etc").is_err());
    }

    #[test]
    fn enforce_refuses_and_permissive_warns() {
        let dir = tempfile::tempdir().unwrap();
        let ks = dir.path().to_str().unwrap();
        assert_eq!(
            resolve(&env(&[]), Some("/x")).unwrap(),
            SecurityDecision::Off
        );
        let enforce = env(&[
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_STRATEGY", "Enforce"),
        ]);
        let e = resolve(&enforce, None).unwrap_err().to_string();
        assert!(e.contains("ROS_SECURITY_KEYSTORE is not set"), "{e}");
        let enforce_ks = env(&[
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_STRATEGY", "Enforce"),
            ("ROS_SECURITY_KEYSTORE", ks),
        ]);
        let e = resolve(&enforce_ks, Some("/bagger_arbiter"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("bagger_arbiter") && e.contains("does not exist"),
            "{e}"
        );
        let permissive = env(&[
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_KEYSTORE", ks),
        ]);
        match resolve(&permissive, Some("/bagger_arbiter")).unwrap() {
            SecurityDecision::Unsecured { warning } => {
                assert!(warning.contains("WITHOUT DDS Security"), "{warning}")
            }
            d => panic!("{d:?}"),
        }
        // A file present but not a certificate is named.
        let enc = dir.path().join("enclaves/bagger_arbiter");
        std::fs::create_dir_all(&enc).unwrap();
        for f in ENCLAVE_FILES {
            std::fs::write(enc.join(f), "junk").unwrap();
        }
        let e = resolve(&enforce_ks, Some("/bagger_arbiter"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("identity_ca.cert.pem: not a PEM certificate"),
            "{e}"
        );
    }
}
