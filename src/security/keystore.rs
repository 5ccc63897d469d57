//! A `ros2 security` keystore made with OpenSSL (the library rustdds's `security` feature
//! links): one self-signed ECDSA P-256 CA that is both the identity and the permissions CA, as
//! `ros2 security create_keystore` makes it, and per enclave a P-256 key, a certificate
//! `CN=<enclave>` signed by the CA, and the governance and permissions XML signed by the CA as
//! S/MIME (`openssl smime -sign -text`, what `ros2 security` writes as .p7s).
//!
//! ```text
//! KEYSTORE/public/{ca,identity_ca,permissions_ca}.cert.pem
//! KEYSTORE/private/{ca,identity_ca,permissions_ca}.key.pem      (0600)
//! KEYSTORE/private/command_mac.key  (0600; `command_mac`, not part of `ros2 security`)
//! KEYSTORE/enclaves/governance.{xml,p7s}
//! KEYSTORE/enclaves/<enclave>/{identity_ca.cert.pem, cert.pem, key.pem,
//!                              permissions_ca.cert.pem, governance.p7s, permissions.{xml,p7s}}
//! ```

use std::path::{Path, PathBuf};

use openssl::asn1::{Asn1Integer, Asn1Time};
use openssl::bn::{BigNum, MsbOption};
use openssl::ec::{EcGroup, EcKey};
use openssl::hash::MessageDigest;
use openssl::nid::Nid;
use openssl::pkcs7::{Pkcs7, Pkcs7Flags};
use openssl::pkey::{PKey, Private};
use openssl::stack::Stack;
use openssl::x509::extension::{BasicConstraints, KeyUsage, SubjectKeyIdentifier};
use openssl::x509::{X509Name, X509};

use super::policy::Policy;
use super::{enclave_dir, SecurityError};

/// How long certificates and permissions are valid: 10 years (as `ros2 security`).
pub const VALID_DAYS: u32 = 3650;
/// The CA's subject.
pub const CA_NAME: &str = "bagger_security_ca";

fn p256_key() -> Result<PKey<Private>, SecurityError> {
    let group = EcGroup::from_curve_name(Nid::X9_62_PRIME256V1)?;
    Ok(PKey::from_ec_key(EcKey::generate(&group)?)?)
}

fn name(cn: &str) -> Result<X509Name, SecurityError> {
    let mut b = X509Name::builder()?;
    b.append_entry_by_nid(Nid::COMMONNAME, cn)?;
    Ok(b.build())
}

fn serial() -> Result<Asn1Integer, SecurityError> {
    let mut bn = BigNum::new()?;
    bn.rand(128, MsbOption::MAYBE_ZERO, false)?;
    Ok(bn.to_asn1_integer()?)
}

/// A certificate for `cn`'s public key, signed by `issuer` (`None`: self-signed CA).
fn certificate(
    cn: &str,
    key: &PKey<Private>,
    issuer: Option<(&X509, &PKey<Private>)>,
) -> Result<X509, SecurityError> {
    let mut b = X509::builder()?;
    b.set_version(2)?;
    let sn = serial()?;
    b.set_serial_number(&sn)?;
    let subject = name(cn)?;
    b.set_subject_name(&subject)?;
    match issuer {
        Some((ca, _)) => b.set_issuer_name(ca.subject_name())?,
        None => b.set_issuer_name(&subject)?,
    }
    b.set_pubkey(key)?;
    let (from, until) = (
        Asn1Time::days_from_now(0)?,
        Asn1Time::days_from_now(VALID_DAYS)?,
    );
    b.set_not_before(&from)?;
    b.set_not_after(&until)?;
    if issuer.is_none() {
        b.append_extension(BasicConstraints::new().critical().ca().build()?)?;
        // digitalSignature too: the CA itself signs the governance and permissions (S/MIME).
        b.append_extension(
            KeyUsage::new()
                .critical()
                .key_cert_sign()
                .crl_sign()
                .digital_signature()
                .build()?,
        )?;
    } else {
        b.append_extension(BasicConstraints::new().critical().build()?)?;
        b.append_extension(KeyUsage::new().critical().digital_signature().build()?)?;
    }
    b.append_extension(SubjectKeyIdentifier::new().build(&b.x509v3_context(None, None))?)?;
    let signer = issuer.map(|(_, k)| k).unwrap_or(key);
    b.sign(signer, MessageDigest::sha256())?;
    Ok(b.build())
}

/// `xml` signed by `ca` as S/MIME, clear text (what `openssl smime -sign -text` writes).
pub fn smime_sign(xml: &[u8], ca: &X509, ca_key: &PKey<Private>) -> Result<Vec<u8>, SecurityError> {
    let flags = Pkcs7Flags::DETACHED | Pkcs7Flags::TEXT;
    let certs = Stack::new()?;
    let p7 = Pkcs7::sign(ca, ca_key, &certs, xml, flags)?;
    Ok(p7.to_smime(xml, flags)?)
}

fn write(path: &Path, bytes: &[u8], private: bool) -> Result<(), SecurityError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| SecurityError::io(dir, e))?;
    }
    std::fs::write(path, bytes).map_err(|e| SecurityError::io(path, e))?;
    if private {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600))
            .map_err(|e| SecurityError::io(path, e))?;
    }
    Ok(())
}

fn read(path: &Path) -> Result<Vec<u8>, SecurityError> {
    std::fs::read(path).map_err(|e| SecurityError::io(path, e))
}

/// Creates a keystore in `dir` (which must not hold one yet): the CA and the signed
/// governance for `policy`'s domains.
pub fn create_keystore(dir: &Path, policy: &Policy) -> Result<(), SecurityError> {
    let ca_cert_path = dir.join("public/ca.cert.pem");
    if ca_cert_path.exists() {
        return Err(SecurityError::Keystore(format!(
            "{} already holds a keystore ({} exists)",
            dir.display(),
            ca_cert_path.display()
        )));
    }
    let key = p256_key()?;
    let ca = certificate(CA_NAME, &key, None)?;
    let cert_pem = ca.to_pem()?;
    let key_pem = key.private_key_to_pem_pkcs8()?;
    for n in ["ca", "identity_ca", "permissions_ca"] {
        write(&dir.join(format!("public/{n}.cert.pem")), &cert_pem, false)?;
        write(&dir.join(format!("private/{n}.key.pem")), &key_pem, true)?;
    }
    // The key the arbiter tags its commands with for robots without DDS Security.
    write(
        &dir.join("private/command_mac.key"),
        super::command_mac::new_key_text()?.as_bytes(),
        true,
    )?;
    let gov = policy.governance_xml();
    write(&dir.join("enclaves/governance.xml"), gov.as_bytes(), false)?;
    write(
        &dir.join("enclaves/governance.p7s"),
        &smime_sign(gov.as_bytes(), &ca, &key)?,
        false,
    )?;
    Ok(())
}

/// The keystore's permissions CA and its key.
fn load_ca(keystore: &Path, which: &str) -> Result<(X509, PKey<Private>), SecurityError> {
    let cert_path = keystore.join(format!("public/{which}.cert.pem"));
    let key_path = keystore.join(format!("private/{which}.key.pem"));
    let cert = X509::from_pem(&read(&cert_path)?).map_err(|e| SecurityError::io(&cert_path, e))?;
    let key = PKey::private_key_from_pem(&read(&key_path)?)
        .map_err(|e| SecurityError::io(&key_path, e))?;
    Ok((cert, key))
}

fn timestamp(t: std::time::SystemTime) -> String {
    // YYYY-MM-DDThh:mm:ss (UTC) from the Unix time, by the civil-from-days algorithm.
    let secs = t
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0);
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// Creates the enclave `enclave` (e.g. `/bagger_arbiter`) in `keystore` with the permissions
/// `policy` grants it. Returns its directory.
pub fn create_enclave(
    keystore: &Path,
    enclave: &str,
    policy: &Policy,
) -> Result<PathBuf, SecurityError> {
    let dir = enclave_dir(keystore, enclave)?;
    if dir == keystore.join("enclaves") {
        return Err(SecurityError::BadEnclave(enclave.to_owned()));
    }
    let now = std::time::SystemTime::now();
    let until = now + std::time::Duration::from_secs(u64::from(VALID_DAYS) * 86_400);
    let permissions = policy
        .permissions_xml(enclave, &timestamp(now), &timestamp(until))
        .ok_or_else(|| {
            SecurityError::Keystore(format!(
                "the policy grants nothing to enclave {enclave} (it names {})",
                policy
                    .enclaves
                    .keys()
                    .cloned()
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })?;
    let (id_ca, id_key) = load_ca(keystore, "identity_ca")?;
    let (perm_ca, perm_key) = load_ca(keystore, "permissions_ca")?;
    let gov_path = keystore.join("enclaves/governance.p7s");
    let governance = read(&gov_path)?;
    let key = p256_key()?;
    let cert = certificate(enclave, &key, Some((&id_ca, &id_key)))?;
    write(&dir.join("key.pem"), &key.private_key_to_pem_pkcs8()?, true)?;
    write(&dir.join("cert.pem"), &cert.to_pem()?, false)?;
    write(&dir.join("identity_ca.cert.pem"), &id_ca.to_pem()?, false)?;
    write(
        &dir.join("permissions_ca.cert.pem"),
        &perm_ca.to_pem()?,
        false,
    )?;
    write(&dir.join("governance.p7s"), &governance, false)?;
    write(&dir.join("permissions.xml"), permissions.as_bytes(), false)?;
    write(
        &dir.join("permissions.p7s"),
        &smime_sign(permissions.as_bytes(), &perm_ca, &perm_key)?,
        false,
    )?;
    Ok(dir)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamps_are_utc_calendar_dates() {
        use std::time::{Duration, UNIX_EPOCH};
        assert_eq!(timestamp(UNIX_EPOCH), "1970-01-01T00:00:00");
        assert_eq!(
            timestamp(UNIX_EPOCH + Duration::from_secs(1_709_210_096)),
            "2024-02-29T12:34:56"
        );
    }

    #[test]
    fn a_keystore_and_enclave_verify_with_openssl() {
        let policy = Policy::parse(
            "enclaves: {/bagger_arbiter: {publish: [command], subscribe: [observation]}}",
        )
        .unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let ks = tmp.path().join("ks");
        create_keystore(&ks, &policy).unwrap();
        assert!(create_keystore(&ks, &policy)
            .unwrap_err()
            .to_string()
            .contains("already holds a keystore"));
        let dir = create_enclave(&ks, "/bagger_arbiter", &policy).unwrap();
        super::super::check_enclave_dir(&dir).unwrap();
        let ca = X509::from_pem(&std::fs::read(dir.join("identity_ca.cert.pem")).unwrap()).unwrap();
        let cert = X509::from_pem(&std::fs::read(dir.join("cert.pem")).unwrap()).unwrap();
        assert!(cert.verify(&ca.public_key().unwrap()).unwrap());
        let cn = cert
            .subject_name()
            .entries_by_nid(Nid::COMMONNAME)
            .next()
            .unwrap();
        assert_eq!(cn.data().as_slice(), b"/bagger_arbiter");
        // The S/MIME permissions verify against the CA, and a changed byte does not.
        let p7s = std::fs::read(dir.join("permissions.p7s")).unwrap();
        let (p7, content) = Pkcs7::from_smime(&p7s).unwrap();
        let content = content.unwrap();
        let mut store = openssl::x509::store::X509StoreBuilder::new().unwrap();
        store.add_cert(ca.clone()).unwrap();
        let store = store.build();
        let certs = Stack::new().unwrap();
        let mut out = Vec::new();
        p7.verify(
            &certs,
            &store,
            Some(&content),
            Some(&mut out),
            Pkcs7Flags::TEXT,
        )
        .unwrap();
        assert!(String::from_utf8(out)
            .unwrap()
            .contains("CN=/bagger_arbiter"));
        let mut forged = content.clone();
        let i = forged.iter().position(|&b| b == b'c').unwrap();
        forged[i] = b'x';
        assert!(p7
            .verify(&certs, &store, Some(&forged), None, Pkcs7Flags::TEXT)
            .is_err());
        assert!(create_enclave(&ks, "/nobody", &policy)
            .unwrap_err()
            .to_string()
            .contains("grants nothing"));
    }
}
