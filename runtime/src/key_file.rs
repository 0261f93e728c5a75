//! Reading the pre-shared key file, and any other secret kept in a file (the relay's control
//! token).
//!
//! The key's text form and the key itself are the protocol's ([`Key::from_hex`]); reading the
//! file is I/O and lives here, with the rest of what touches the operating system. A secret
//! file that group or others may read, write or execute is refused, as OpenSSH refuses a
//! private key with loose permissions: a secret that others can read authenticates nothing.

use std::io::Read;
use std::path::{Path, PathBuf};

use ncs_protocol::{Key, KeyError};

/// Why a key file could not be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum KeyFileError {
    /// The file could not be opened or read.
    #[error("cannot read key file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Group or others have permissions on the file.
    #[error(
        "key file {path} has mode {mode:04o}: group and others must have no access (run `chmod 600 {path}`)"
    )]
    TooPermissive {
        /// The file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// The file does not hold a key.
    #[error("key file {path} does not hold a key: {source}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong with the text.
        source: KeyError,
    },
}

/// Read a key file, refusing one that group or others have any permission on.
///
/// The mode is checked on the opened file (not on the path before opening), so the file
/// read is the file checked.
pub fn load(path: &Path) -> Result<Key, KeyFileError> {
    // A key file is 64 digits and a newline.
    let text = read_private(path, 4096)?;
    Key::from_hex(&text).map_err(|source| KeyFileError::Format {
        path: path.to_path_buf(),
        source,
    })
}

/// Read a secret file as text, refusing one that group or others have any permission on, and
/// reading at most `limit` bytes of it (a secret is short; a huge file is not read into
/// memory). The caller parses the text; [`KeyFileError::Format`] is never returned from here.
///
/// The mode is checked on the opened file (not on the path before opening), so the file
/// read is the file checked.
pub fn read_private(path: &Path, limit: u64) -> Result<String, KeyFileError> {
    let io = |source| KeyFileError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = file.metadata().map_err(io)?.permissions().mode() & 0o7777;
        if mode & 0o077 != 0 {
            return Err(KeyFileError::TooPermissive {
                path: path.to_path_buf(),
                mode,
            });
        }
    }
    let mut text = String::new();
    file.take(limit).read_to_string(&mut text).map_err(io)?;
    Ok(text)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    const HEX: &str = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";

    /// A key file in its own scratch directory, removed when the returned `TempDir` drops.
    fn temp_file(name: &str, contents: &str, mode: u32) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::Builder::new()
            .prefix("ncs-runtime-key-")
            .tempdir()
            .unwrap();
        let path = dir.path().join(name);
        std::fs::write(&path, contents).unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).unwrap();
        }
        (dir, path)
    }

    #[test]
    fn loads_a_private_key_file() {
        let (_dir, path) = temp_file("good.key", &format!("{HEX}\n"), 0o600);
        assert_eq!(load(&path).unwrap().to_hex(), HEX);
    }

    #[cfg(unix)]
    #[test]
    fn refuses_a_file_others_can_read() {
        for mode in [0o644, 0o640, 0o604, 0o620] {
            let (_dir, path) = temp_file(&format!("loose-{mode:o}.key"), HEX, mode);
            match load(&path) {
                Err(KeyFileError::TooPermissive { mode: m, .. }) => assert_eq!(m, mode),
                other => panic!("mode {mode:o}: expected TooPermissive, got {other:?}"),
            }
            let message = load(&path).unwrap_err().to_string();
            assert!(message.contains("chmod 600"), "{message}");
        }
    }

    #[cfg(unix)]
    #[test]
    fn any_secret_file_is_read_only_when_private() {
        let (_dir, path) = temp_file("token", "s3cret-token\n", 0o600);
        assert_eq!(read_private(&path, 4096).unwrap(), "s3cret-token\n");
        assert_eq!(
            read_private(&path, 3).unwrap(),
            "s3c",
            "at most the limit is read"
        );
        let (_dir, path) = temp_file("token", "s3cret-token\n", 0o604);
        assert!(matches!(
            read_private(&path, 4096),
            Err(KeyFileError::TooPermissive { mode: 0o604, .. })
        ));
    }

    #[test]
    fn reports_missing_and_malformed_files() {
        let missing = std::env::temp_dir().join("ncs-runtime-no-such-key-file");
        assert!(matches!(load(&missing), Err(KeyFileError::Io { .. })));
        let (_dir, path) = temp_file("short.key", "abcd", 0o600);
        assert!(matches!(
            load(&path),
            Err(KeyFileError::Format {
                source: KeyError::WrongLength { found: 4 },
                ..
            })
        ));
    }
}
