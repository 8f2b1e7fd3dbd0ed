//! TLS with mutual authentication and access control for a team over Zenoh (cargo
//! feature `zenoh`; `fedaif zenoh-tls`).
//!
//! [`write_team`] makes a certificate authority for one team, a certificate and key for
//! the world and for every robot (signed by it, common names `fedaif-world` and
//! `fedaif-robot<i>`), and one Zenoh configuration file per party that holds its own key,
//! its certificate and the authority's certificate inline (base64), so that a host needs
//! its one file and nothing else:
//!
//! - the world's ([`world_config`]) is a Zenoh peer that listens on `tls/HOST:PORT` alone,
//!   demands a client certificate of the team's authority (`enable_mtls`), and enforces
//!   Zenoh's access control: everything is denied but what each robot's certificate
//!   (by its common name) needs. Robot i may put on its own streams only
//!   (`fedaif/*/blocks/robot<i>`, `fedaif/*/actions/<i>`), subscribe to the blocks and to
//!   its own control key, receive those, and learn who subscribes to the blocks and the
//!   actions (Zenoh sends a client's puts only to subscribers it knows of). So no robot can put in another's name, send
//!   or read another's control messages, and a certificate of the authority that is no
//!   robot's can do nothing;
//! - robot i's ([`robot_config`]) is a Zenoh client that connects to the world's endpoint
//!   and checks that the world's certificate names that host.
//!
//! The files hold private keys: they are created readable by their owner only, and a
//! directory that already holds any of them is refused (nothing is overwritten). The
//! authority's own key is not kept: a larger team, or a lost robot's key, means a new run
//! of `fedaif zenoh-tls` and new files for every host.

use std::io::Write;
use std::path::{Path, PathBuf};

use base64::Engine;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair, KeyUsagePurpose,
};
use serde_json::{Value, json};

/// What can go wrong making a team's TLS files.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// Making a key or a certificate failed.
    #[error("making the certificate of {whom}: {reason}")]
    Certificate {
        /// Whose certificate.
        whom: String,
        /// rcgen's reason.
        reason: String,
    },
    /// The world's address is not `HOST:PORT`.
    #[error("the world's address {0:?} is not HOST:PORT (such as 127.0.0.1:7447 or world.local:7447)")]
    Address(String),
    /// A file could not be written, or would be overwritten.
    #[error("{path}: {reason}")]
    File {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// A certificate and its private key, PEM.
#[derive(Debug, Clone)]
pub struct Credentials {
    /// The certificate (PEM).
    pub cert_pem: String,
    /// Its private key (PEM).
    pub key_pem: String,
}

/// A team's certificate authority.
pub struct Authority {
    issuer: Issuer<'static, KeyPair>,
    cert_pem: String,
    days: u32,
}

impl std::fmt::Debug for Authority {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Authority")
            .field("days", &self.days)
            .finish_non_exhaustive()
    }
}

/// The validity of certificates made now: from a day ago (clocks of hosts differ) for
/// `days` days.
fn validity(params: &mut CertificateParams, days: u32) {
    let now = time::OffsetDateTime::now_utc();
    params.not_before = now - time::Duration::days(1);
    params.not_after = now + time::Duration::days(i64::from(days));
}

impl Authority {
    /// A new authority (an ECDSA P-256 key) whose certificates are valid for `days` days.
    pub fn new(name: &str, days: u32) -> Result<Self, TlsError> {
        let bad = |e: rcgen::Error| TlsError::Certificate {
            whom: name.to_string(),
            reason: e.to_string(),
        };
        let mut params = CertificateParams::new(Vec::<String>::new()).map_err(bad)?;
        params.distinguished_name.push(DnType::CommonName, name);
        params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        validity(&mut params, days);
        let key = KeyPair::generate().map_err(bad)?;
        let cert_pem = params.self_signed(&key).map_err(bad)?.pem();
        Ok(Self {
            issuer: Issuer::new(params, key),
            cert_pem,
            days,
        })
    }

    /// The authority's certificate (PEM): what every party trusts.
    pub fn cert_pem(&self) -> &str {
        &self.cert_pem
    }

    /// A certificate with common name `cn`, for the host names or IP addresses `hosts`
    /// (a server's; empty for a client), usable by a TLS server and client alike.
    pub fn issue(&self, cn: &str, hosts: &[String]) -> Result<Credentials, TlsError> {
        let bad = |e: rcgen::Error| TlsError::Certificate {
            whom: cn.to_string(),
            reason: e.to_string(),
        };
        let mut params = CertificateParams::new(hosts.to_vec()).map_err(bad)?;
        params.distinguished_name.push(DnType::CommonName, cn);
        params.use_authority_key_identifier_extension = true;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
        validity(&mut params, self.days);
        let key = KeyPair::generate().map_err(bad)?;
        let cert = params.signed_by(&key, &self.issuer).map_err(bad)?;
        Ok(Credentials {
            cert_pem: cert.pem(),
            key_pem: key.serialize_pem(),
        })
    }
}

/// The common name of robot `i`'s certificate.
pub fn robot_name(i: usize) -> String {
    format!("fedaif-robot{i}")
}

/// The common name of the world's certificate.
pub const WORLD_NAME: &str = "fedaif-world";

fn b64(pem: &str) -> String {
    base64::engine::general_purpose::STANDARD.encode(pem)
}

/// Split `HOST:PORT` (`[v6]:PORT` too) into its host and the whole.
fn host_of(address: &str) -> Result<String, TlsError> {
    let bad = || TlsError::Address(address.to_string());
    let (host, port) = address.rsplit_once(':').ok_or_else(bad)?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() || port.parse::<u16>().map_or(true, |p| p == 0) {
        return Err(bad());
    }
    Ok(host.to_string())
}

/// The access-control rules of a team of `robots`: robot i may put on its own streams,
/// subscribe to the blocks and its control key, and receive those; everything else is
/// denied (`subject` names robot i's certificate by its common name).
fn access_control(robots: usize) -> Value {
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for i in 0..robots {
        let r = format!("robot{i}");
        let reads = json!(["fedaif/*/blocks/*", format!("fedaif/*/control/{i}")]);
        let sends = json!([format!("fedaif/*/blocks/robot{i}"), format!("fedaif/*/actions/{i}")]);
        rules.push(json!({
            "id": format!("{r}-sends"), "messages": ["put"], "flows": ["ingress"], "permission": "allow",
            "key_exprs": sends,
        }));
        // A client's publisher asks which subscribers match its key (an interest, which
        // the access control judges as a subscriber declaration): robot i's on its own
        // streams.
        let mut declares = reads.as_array().expect("an array").clone();
        declares.extend(sends.as_array().expect("an array").iter().cloned());
        rules.push(json!({
            "id": format!("{r}-subscribes"), "messages": ["declare_subscriber"], "flows": ["ingress"],
            "permission": "allow", "key_exprs": declares,
        }));
        rules.push(json!({
            "id": format!("{r}-receives"), "messages": ["put"], "flows": ["egress"], "permission": "allow",
            "key_exprs": reads,
        }));
        // Zenoh sends a client's puts only to subscribers it has been told of: robot i
        // learns of the subscribers to the streams it puts on (the world's and its
        // teammates').
        rules.push(json!({
            "id": format!("{r}-learns"), "messages": ["declare_subscriber"], "flows": ["egress"],
            "permission": "allow", "key_exprs": ["fedaif/*/blocks/*", "fedaif/*/actions/*"],
        }));
        subjects.push(json!({ "id": r, "cert_common_names": [robot_name(i)] }));
        policies.push(json!({
            "rules": [
                format!("{r}-sends"), format!("{r}-subscribes"), format!("{r}-receives"), format!("{r}-learns"),
            ],
            "subjects": [r],
        }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// The world's Zenoh configuration: a peer listening on `tls/<address>` alone, requiring
/// a client certificate of the authority `ca_pem`, with the access control of a team of
/// `robots`.
pub fn world_config(ca_pem: &str, own: &Credentials, address: &str, robots: usize) -> Result<Value, TlsError> {
    host_of(address)?;
    Ok(json!({
        "mode": "peer",
        "listen": { "endpoints": [format!("tls/{address}")] },
        "scouting": { "multicast": { "enabled": false } },
        "transport": { "link": { "tls": {
            "root_ca_certificate_base64": b64(ca_pem),
            "listen_certificate_base64": b64(&own.cert_pem),
            "listen_private_key_base64": b64(&own.key_pem),
            "enable_mtls": true,
        } } },
        "access_control": access_control(robots),
    }))
}

/// A robot's Zenoh configuration: a client that connects to `tls/<address>` with its own
/// certificate and trusts the authority `ca_pem` alone.
pub fn robot_config(ca_pem: &str, own: &Credentials, address: &str) -> Result<Value, TlsError> {
    host_of(address)?;
    Ok(json!({
        "mode": "client",
        "connect": { "endpoints": [format!("tls/{address}")] },
        "scouting": { "multicast": { "enabled": false } },
        "transport": { "link": { "tls": {
            "root_ca_certificate_base64": b64(ca_pem),
            "connect_certificate_base64": b64(&own.cert_pem),
            "connect_private_key_base64": b64(&own.key_pem),
            "enable_mtls": true,
            "verify_name_on_connect": true,
        } } },
    }))
}

/// The files [`write_team`] writes in its directory: `world.json5`, then
/// `robot<i>.json5` for every robot, then `ca.pem` (the authority's certificate, for
/// inspection: every file holds it).
pub fn team_files(dir: &Path, robots: usize) -> Vec<PathBuf> {
    std::iter::once("world.json5".to_string())
        .chain((0..robots).map(|i| format!("robot{i}.json5")))
        .chain(std::iter::once("ca.pem".to_string()))
        .map(|f| dir.join(f))
        .collect()
}

/// Write a file that must not exist yet, readable and writable by its owner only.
fn write_new(path: &Path, text: &str) -> Result<(), TlsError> {
    use std::os::unix::fs::OpenOptionsExt;
    let fail = |e: std::io::Error| TlsError::File {
        path: path.to_path_buf(),
        reason: if e.kind() == std::io::ErrorKind::AlreadyExists {
            "exists already; fedaif zenoh-tls overwrites no key (remove the old files, or choose another directory)"
                .to_string()
        } else {
            e.to_string()
        },
    };
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .map_err(fail)?;
    f.write_all(text.as_bytes()).and_then(|()| f.sync_all()).map_err(fail)
}

/// Make a new authority and the Zenoh configuration of the world (listening on
/// `tls/<address>`, its certificate naming that host) and of each of `robots` robots in
/// `dir` (created if missing); the files are those of [`team_files`]. Certificates are
/// valid for `days` days. Nothing is written when a file exists already.
pub fn write_team(dir: &Path, robots: usize, address: &str, days: u32) -> Result<Vec<PathBuf>, TlsError> {
    let host = host_of(address)?;
    let files = team_files(dir, robots);
    if dir.exists() && !dir.is_dir() {
        return Err(TlsError::File {
            path: dir.to_path_buf(),
            reason: "is not a directory (--dir names the directory to write the files in)".to_string(),
        });
    }
    std::fs::create_dir_all(dir).map_err(|e| TlsError::File {
        path: dir.to_path_buf(),
        reason: format!("creating the directory: {e}"),
    })?;
    if let Some(f) = files.iter().find(|f| f.exists()) {
        return Err(TlsError::File {
            path: f.clone(),
            reason:
                "exists already; fedaif zenoh-tls overwrites no key (remove the old files, or choose another directory)"
                    .to_string(),
        });
    }
    let ca = Authority::new("fedaif team authority", days)?;
    let world = ca.issue(WORLD_NAME, &[host])?;
    let mut texts = vec![world_config(ca.cert_pem(), &world, address, robots)?];
    for i in 0..robots {
        let own = ca.issue(&robot_name(i), &[])?;
        texts.push(robot_config(ca.cert_pem(), &own, address)?);
    }
    for (path, config) in files.iter().zip(&texts) {
        let text = serde_json::to_string_pretty(config).expect("JSON values serialize");
        write_new(path, &(text + "\n"))?;
    }
    write_new(&files[files.len() - 1], ca.cert_pem())?;
    Ok(files)
}
