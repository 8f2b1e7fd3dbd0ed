//! The run's secret: 32 random bytes that every process of a team knows and no other
//! process does, so that a Hello proves its sender was started for the run.
//!
//! - The launcher creates the secret and passes it to its children in a file only the
//!   user can read (mode 0600, in the temporary directory, never on a command line);
//!   processes started by hand are pointed at a file with `--secret FILE` (the world
//!   creates it when it does not exist).
//! - A robot's Hello carries a keyed BLAKE3 hash of its robot id, nonce, fingerprint and
//!   pid under the secret ([`RunSecret::sign_hello`]); the world admits only a Hello
//!   whose hash checks ([`RunSecret::verify_hello`]) and counts the others. The nonce is
//!   fresh per process, and the world ignores a Hello that repeats the admitted nonce, so
//!   a copied Hello admits no one.
//! - In-process teams ([`super::TeamSpec`] without a secret) use the all-zero key: they
//!   have no other process to keep out.

use std::io::Write;
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use super::protocol::Hello;

/// Bytes of a secret.
pub const SECRET_LEN: usize = 32;

/// A run's secret. Its `Debug` shows nothing of the key.
#[derive(Clone, PartialEq, Eq, Default)]
pub struct RunSecret([u8; SECRET_LEN]);

impl std::fmt::Debug for RunSecret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("RunSecret(..)")
    }
}

/// Why a secret file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum SecretError {
    /// Reading or writing the file failed.
    #[error("the run's secret {}: {what}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a secret.
    #[error("the run's secret {}: {what}", path.display())]
    Bad {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
}

impl RunSecret {
    /// A fresh secret from the operating system's random source.
    pub fn generate() -> Self {
        use rand::TryRngCore;
        let mut key = [0u8; SECRET_LEN];
        rand::rngs::OsRng
            .try_fill_bytes(&mut key)
            .expect("the operating system's random source works");
        Self(key)
    }

    /// The secret of raw `bytes` (tests).
    pub fn from_bytes(bytes: [u8; SECRET_LEN]) -> Self {
        Self(bytes)
    }

    fn hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }

    /// Write a fresh secret to `path`, which must not exist: created with mode 0600,
    /// complete before it appears under its name (written to a private file beside it,
    /// then linked), so a reader never sees half a key.
    pub fn create(path: &Path) -> Result<Self, SecretError> {
        let s = Self::generate();
        let io = |what| {
            move |source| SecretError::Io {
                path: path.to_path_buf(),
                what,
                source,
            }
        };
        let tmp = path.with_extension(format!("tmp{}", std::process::id()));
        let _ = std::fs::remove_file(&tmp);
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&tmp)
            .map_err(io("creating it"))?;
        let written = f.write_all((s.hex() + "\n").as_bytes()).and_then(|()| f.sync_all());
        let linked = written.and_then(|()| std::fs::hard_link(&tmp, path));
        let _ = std::fs::remove_file(&tmp);
        linked.map_err(io("creating it"))?;
        Ok(s)
    }

    /// Read the secret in `path`, refusing a file that others than its owner may read.
    pub fn read(path: &Path) -> Result<Self, SecretError> {
        let bad = |what: String| SecretError::Bad {
            path: path.to_path_buf(),
            what,
        };
        let meta = std::fs::metadata(path).map_err(|source| SecretError::Io {
            path: path.to_path_buf(),
            what: "reading it",
            source,
        })?;
        if !meta.is_file() {
            return Err(bad("not a regular file".into()));
        }
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(bad(format!(
                "mode {mode:03o} lets other users read it (chmod 600 it, or let fedaif create a new one)"
            )));
        }
        let text = std::fs::read_to_string(path).map_err(|source| SecretError::Io {
            path: path.to_path_buf(),
            what: "reading it",
            source,
        })?;
        let hex = text.trim_end_matches('\n');
        if hex.len() != 2 * SECRET_LEN || !hex.bytes().all(|c| c.is_ascii_hexdigit()) {
            return Err(bad(format!(
                "not {} hexadecimal digits (it holds {} bytes)",
                2 * SECRET_LEN,
                text.len()
            )));
        }
        let mut key = [0u8; SECRET_LEN];
        for (k, b) in key.iter_mut().enumerate() {
            *b = u8::from_str_radix(&hex[2 * k..2 * k + 2], 16).map_err(|e| bad(e.to_string()))?;
        }
        Ok(Self(key))
    }

    /// The secret in `path`, created there first if the file does not exist (another
    /// process creating it at the same moment is fine: both then read the same key).
    pub fn read_or_create(path: &Path) -> Result<Self, SecretError> {
        match Self::create(path) {
            Ok(s) => Ok(s),
            Err(SecretError::Io { source, .. }) if source.kind() == std::io::ErrorKind::AlreadyExists => {
                Self::read(path)
            }
            Err(e) => Err(e),
        }
    }

    fn hello_tag(&self, robot: u16, h: &Hello) -> blake3::Hash {
        let mut m = Vec::with_capacity(64);
        m.extend_from_slice(b"fedaif hello v3\0");
        m.extend_from_slice(&robot.to_le_bytes());
        m.extend_from_slice(&h.nonce.to_le_bytes());
        m.extend_from_slice(&h.fingerprint.to_le_bytes());
        m.extend_from_slice(&h.pid.to_le_bytes());
        m.extend_from_slice(&h.sent_ns.to_le_bytes());
        m.extend_from_slice(&h.publisher);
        blake3::keyed_hash(&self.0, &m)
    }

    /// Set `h.mac` to robot `robot`'s proof of the secret for the Hello's other fields.
    pub fn sign_hello(&self, robot: u16, h: &mut Hello) {
        h.mac = *self.hello_tag(robot, h).as_bytes();
    }

    /// Whether `h.mac` proves the secret for robot `robot` and the Hello's other fields
    /// (compared in constant time).
    pub fn verify_hello(&self, robot: u16, h: &Hello) -> bool {
        self.hello_tag(robot, h) == blake3::Hash::from_bytes(h.mac)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hello() -> Hello {
        Hello {
            nonce: 7,
            fingerprint: 11,
            pid: 13,
            reserved: 0,
            sent_ns: 17,
            publisher: [5; 16],
            mac: [0; 32],
        }
    }

    /// A signed Hello verifies for its robot and key only, and any changed field breaks it.
    #[test]
    fn a_hello_verifies_only_with_the_key_robot_and_fields_it_was_signed_for() {
        let (a, b) = (RunSecret::generate(), RunSecret::generate());
        assert_ne!(a, b);
        let mut h = hello();
        assert!(!a.verify_hello(1, &h), "an unsigned Hello");
        a.sign_hello(1, &mut h);
        assert!(a.verify_hello(1, &h));
        assert!(!b.verify_hello(1, &h), "another run's key");
        assert!(!a.verify_hello(2, &h), "another robot");
        for f in 0..5 {
            let mut g = h;
            match f {
                0 => g.nonce += 1,
                1 => g.fingerprint ^= 1,
                2 => g.pid += 1,
                3 => g.sent_ns += 1,
                _ => g.publisher[15] ^= 1,
            }
            assert!(!a.verify_hello(1, &g), "field {f} changed");
        }
        assert_eq!(format!("{a:?}"), "RunSecret(..)");
    }

    /// A created file is private and reads back; a readable-by-others, short or missing
    /// file is refused naming the file and what is wrong.
    #[test]
    fn secret_files_are_private_and_checked() {
        let dir = std::env::temp_dir().join(format!("fedaif-secret-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("run.secret");
        let s = RunSecret::create(&p).unwrap();
        assert_eq!(std::fs::metadata(&p).unwrap().permissions().mode() & 0o777, 0o600);
        assert_eq!(RunSecret::read(&p).unwrap(), s);
        assert_eq!(RunSecret::read_or_create(&p).unwrap(), s, "an existing file is read");
        assert!(
            matches!(RunSecret::create(&p), Err(SecretError::Io { .. })),
            "never overwritten"
        );
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = RunSecret::read(&p).unwrap_err().to_string();
        assert!(e.contains("run.secret") && e.contains("644"), "{e}");
        let short = dir.join("short");
        std::fs::write(&short, "abcd\n").unwrap();
        std::fs::set_permissions(&short, std::fs::Permissions::from_mode(0o600)).unwrap();
        let e = RunSecret::read(&short).unwrap_err().to_string();
        assert!(e.contains("64 hexadecimal digits"), "{e}");
        let e = RunSecret::read(&dir.join("missing")).unwrap_err().to_string();
        assert!(e.contains("missing") && e.contains("reading it"), "{e}");
        let fresh = dir.join("fresh.secret");
        let s2 = RunSecret::read_or_create(&fresh).unwrap();
        assert_eq!(RunSecret::read(&fresh).unwrap(), s2);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
