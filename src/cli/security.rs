//! `bagger security`: a `ros2 security` keystore and its enclaves, without a ROS install.

use std::path::PathBuf;

use anyhow::Context;

use bagger::security::keystore::{create_enclave, create_keystore};
use bagger::security::policy::Policy;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Creates a keystore: an ECDSA P-256 CA (identity and permissions) and the signed
    /// governance (authenticated participants only, everything encrypted).
    CreateKeystore {
        /// The keystore directory (created; must not hold a keystore yet).
        dir: PathBuf,
        /// The policy file (its `domains` go into the governance).
        #[arg(long, default_value = "config/security_policy.yaml")]
        policy: PathBuf,
    },
    /// Creates an enclave: key, certificate CN=ENCLAVE, and the permissions the policy grants
    /// it, signed by the keystore's CA. Use it with ROS_SECURITY_KEYSTORE=DIR,
    /// ROS_SECURITY_ENABLE=true and `--ros-args --enclave ENCLAVE`.
    CreateEnclave {
        /// The keystore directory.
        dir: PathBuf,
        /// The enclave, e.g. /bagger_arbiter (a key of the policy's `enclaves`).
        enclave: String,
        #[arg(long, default_value = "config/security_policy.yaml")]
        policy: PathBuf,
    },
}

pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        Command::CreateKeystore { dir, policy } => {
            let p = Policy::load(&policy)?;
            create_keystore(&dir, &p)
                .with_context(|| format!("creating the keystore {}", dir.display()))?;
            println!("keystore {} created", dir.display());
        }
        Command::CreateEnclave {
            dir,
            enclave,
            policy,
        } => {
            let p = Policy::load(&policy)?;
            let e = create_enclave(&dir, &enclave, &p)
                .with_context(|| format!("creating enclave {enclave} in {}", dir.display()))?;
            println!("enclave {enclave} created in {}", e.display());
        }
    }
    Ok(())
}
