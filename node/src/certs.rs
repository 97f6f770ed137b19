//! A robot's certificates for Zenoh's mutual TLS: one certificate authority per robot, and a
//! certificate and key for each identity the hub's access control tells apart by common name
//! (the hub itself, planner, servo, perception, sim (the hardware), operator, recorder). Made
//! with rcgen; [`CertSet::write`] puts them in a directory as `ca.pem`, `<identity>.pem` and
//! `<identity>.key`, keys readable by their owner only.

use std::path::{Path, PathBuf};

use hexapod_model::keys::Process;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose, SanType,
};
use thiserror::Error;

/// The hub's identity: the router's server certificate, named for the addresses it is dialled
/// at.
pub const HUB: &str = "hub";

/// Every identity, the hub first.
pub fn identities() -> Vec<&'static str> {
    std::iter::once(HUB)
        .chain(
            [
                Process::Planner,
                Process::Servo,
                Process::Perception,
                Process::Sim,
                Process::Operator,
                Process::Recorder,
            ]
            .map(Process::name),
        )
        .collect()
}

/// Why certificates could not be made or written.
#[derive(Debug, Error)]
pub enum CertError {
    #[error("making the certificates: {0}")]
    Rcgen(#[from] rcgen::Error),
    #[error("`{0}` is neither an IP address nor a DNS name for the hub's certificate")]
    Host(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{0} exists already: certificates are not overwritten (remove it, or pick another directory)")]
    Exists(PathBuf),
}

/// One identity's certificate and key, PEM.
#[derive(Debug, Clone)]
pub struct IdentityCert {
    pub identity: String,
    pub cert_pem: String,
    pub key_pem: String,
}

/// A robot's authority and every identity's certificate.
#[derive(Debug, Clone)]
pub struct CertSet {
    pub ca_pem: String,
    /// The authority's key: kept to issue more, off the robot.
    pub ca_key_pem: String,
    pub identities: Vec<IdentityCert>,
}

/// Whether `name` is a DNS name: dot-separated labels of letters, digits and inner hyphens.
fn is_dns_name(name: &str) -> bool {
    name.len() <= 253
        && name.split('.').all(|label| {
            (1..=63).contains(&label.len())
                && label
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b == b'-')
                && !label.starts_with('-')
                && !label.ends_with('-')
        })
}

/// Valid from a day ago (clocks differ) for `days`.
fn validity(params: &mut CertificateParams, days: u32) {
    let now = time::OffsetDateTime::now_utc();
    params.not_before = now - time::Duration::days(1);
    params.not_after = now + time::Duration::days(i64::from(days));
}

/// The authority of robot `robot_id` and a certificate for each identity, valid for `days`; the
/// hub's names the addresses and host names it is reached at (`hosts`).
pub fn issue(robot_id: &str, hosts: &[String], days: u32) -> Result<CertSet, CertError> {
    let mut ca = CertificateParams::new(Vec::new())?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.distinguished_name
        .push(DnType::CommonName, format!("hexapod {robot_id} CA"));
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    validity(&mut ca, days);
    let ca_key = KeyPair::generate()?;
    let ca_cert = ca.self_signed(&ca_key)?;
    let ca_key_pem = ca_key.serialize_pem();
    let issuer = Issuer::new(ca, ca_key);
    let mut names = Vec::new();
    for host in hosts {
        names.push(match host.parse::<std::net::IpAddr>() {
            Ok(ip) => SanType::IpAddress(ip),
            Err(_) if is_dns_name(host) => SanType::DnsName(
                host.as_str()
                    .try_into()
                    .map_err(|_| CertError::Host(host.clone()))?,
            ),
            Err(_) => return Err(CertError::Host(host.clone())),
        });
    }
    let mut certs = Vec::new();
    for identity in identities() {
        let mut params = CertificateParams::new(Vec::new())?;
        params.distinguished_name.push(DnType::CommonName, identity);
        params
            .distinguished_name
            .push(DnType::OrganizationName, format!("hexapod {robot_id}"));
        params.key_usages = vec![
            KeyUsagePurpose::DigitalSignature,
            KeyUsagePurpose::KeyEncipherment,
        ];
        // Every identity is a client of the hub; the hub also serves.
        params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ClientAuth];
        if identity == HUB {
            params
                .extended_key_usages
                .push(ExtendedKeyUsagePurpose::ServerAuth);
            params.subject_alt_names = names.clone();
        }
        params.use_authority_key_identifier_extension = true;
        validity(&mut params, days);
        let key = KeyPair::generate()?;
        let cert = params.signed_by(&key, &issuer)?;
        certs.push(IdentityCert {
            identity: identity.to_string(),
            cert_pem: cert.pem(),
            key_pem: key.serialize_pem(),
        });
    }
    Ok(CertSet {
        ca_pem: ca_cert.pem(),
        ca_key_pem,
        identities: certs,
    })
}

impl CertSet {
    /// Write into `dir` (made if missing): `ca.pem`, `ca.key`, `<identity>.pem` and
    /// `<identity>.key`, keys with mode 0600. Nothing is overwritten.
    pub fn write(&self, dir: &Path) -> Result<Vec<PathBuf>, CertError> {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        std::fs::create_dir_all(dir).map_err(|source| CertError::Io {
            path: dir.to_owned(),
            source,
        })?;
        let mut files = vec![
            (dir.join("ca.pem"), &self.ca_pem, 0o644),
            (dir.join("ca.key"), &self.ca_key_pem, 0o600),
        ];
        for id in &self.identities {
            files.push((
                dir.join(format!("{}.pem", id.identity)),
                &id.cert_pem,
                0o644,
            ));
            files.push((dir.join(format!("{}.key", id.identity)), &id.key_pem, 0o600));
        }
        if let Some((path, ..)) = files.iter().find(|(path, ..)| path.exists()) {
            return Err(CertError::Exists(path.clone()));
        }
        let mut written = Vec::new();
        for (path, text, mode) in files {
            let io = |source| CertError::Io {
                path: path.clone(),
                source,
            };
            // Created with its mode, so a key is never readable by others, even for a moment.
            let mut file = std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .mode(mode)
                .open(&path)
                .map_err(io)?;
            file.write_all(text.as_bytes()).map_err(io)?;
            written.push(path);
        }
        Ok(written)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("hexapod-certs-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn every_identity_gets_a_certificate_of_the_robots_authority_and_a_private_key() {
        let dir = scratch("issue");
        let set = issue("r1", &["127.0.0.1".into(), "robot.local".into()], 30).unwrap();
        let written = set.write(&dir).unwrap();
        assert_eq!(written.len(), 2 + 2 * identities().len());
        for id in identities() {
            let key = dir.join(format!("{id}.key"));
            let mode = std::fs::metadata(&key).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode, 0o600, "{}", key.display());
        }
        assert_eq!(
            std::fs::metadata(dir.join("ca.key"))
                .unwrap()
                .permissions()
                .mode()
                & 0o777,
            0o600
        );
        // Independently: OpenSSL verifies each against the authority, reads its common name,
        // and the hub's names.
        for id in identities() {
            let cert = dir.join(format!("{id}.pem"));
            let verify = std::process::Command::new("openssl")
                .args(["verify", "-CAfile"])
                .arg(dir.join("ca.pem"))
                .arg(&cert)
                .output()
                .expect("openssl runs");
            assert!(
                verify.status.success(),
                "{id}: {}",
                String::from_utf8_lossy(&verify.stdout)
            );
            let text = std::process::Command::new("openssl")
                .args([
                    "x509",
                    "-noout",
                    "-subject",
                    "-ext",
                    "subjectAltName",
                    "-in",
                ])
                .arg(&cert)
                .output()
                .unwrap();
            let text = String::from_utf8_lossy(&text.stdout).into_owned();
            assert!(text.contains(&format!("CN = {id}")), "{text}");
            if id == HUB {
                assert!(text.contains("IP Address:127.0.0.1"), "{text}");
                assert!(text.contains("DNS:robot.local"), "{text}");
            }
        }
        // Another robot's authority does not vouch for this robot's servo.
        let other = scratch("other");
        issue("r2", &[], 30).unwrap().write(&other).unwrap();
        let verify = std::process::Command::new("openssl")
            .args(["verify", "-CAfile"])
            .arg(other.join("ca.pem"))
            .arg(dir.join("servo.pem"))
            .output()
            .unwrap();
        assert!(!verify.status.success());
        // Nothing is overwritten.
        assert!(matches!(set.write(&dir), Err(CertError::Exists(_))));
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::remove_dir_all(&other);
        assert!(matches!(
            issue("r1", &["not a host!".into()], 30),
            Err(CertError::Host(_))
        ));
    }
}
