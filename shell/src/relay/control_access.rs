//! Who may use the relay's control socket: the bearer token, and the decision on each request.
//!
//! Why a token: one `PUT` to the control socket changes the network under a running
//! experiment (a profile with 2 s of delay), and binding to loopback keeps out other hosts but
//! not the other users of this one. So every request that changes state (any method but `GET`
//! and `HEAD`) must carry `Authorization: Bearer TOKEN`, the token a file of the relay's
//! operator holds (mode 0600, read at start through [`ncs_runtime::key_file::read_private`],
//! which refuses a file that group or others may read, as for the project's key files).
//! Reads (stats, metrics, the profile in force) stay open on loopback, where only this host's
//! users reach them; off loopback they need the token too.
//!
//! Secure by default: without a token, changes are refused ([`ControlAccess::ReadOnly`]) with a
//! message saying how to configure one; [`ControlAccess::Insecure`] (`--control-insecure`)
//! lets anyone who reaches the socket change the network, for a single-user host.
//!
//! The configured token is kept only as its BLAKE3 digest, and a presented token is compared
//! by digest with a constant-time comparison, so neither where the first wrong byte is nor the
//! token's length shows in how long a refusal takes. The decision itself ([`decide`]) is plain
//! data in, verdict out, so every case is tested without a socket.

use std::path::Path;

use ncs_runtime::key_file::{KeyFileError, read_private};

/// Shortest token accepted (characters): 16 random characters of the token alphabet are
/// about 96 bits; the launchers write 64 hexadecimal digits (256 bits).
pub const MIN_TOKEN_LEN: usize = 16;
/// Longest token file read (bytes).
const MAX_TOKEN_FILE: u64 = 4096;

/// A control token, kept as its digest. `Debug` never shows it.
#[derive(Clone, PartialEq, Eq)]
pub struct ControlToken {
    digest: [u8; 32],
}

impl std::fmt::Debug for ControlToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ControlToken(<redacted>)")
    }
}

/// Why a text is not a control token.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum TokenError {
    /// Too short to be secret.
    #[error(
        "the token has {found} characters; at least {MIN_TOKEN_LEN} are needed (e.g. `head -c 32 /dev/urandom | od -An -tx1 | tr -d ' \\n'`)"
    )]
    TooShort {
        /// Characters found (surrounding whitespace removed).
        found: usize,
    },
    /// A character that cannot travel in `Authorization: Bearer` (RFC 6750 `b64token`).
    #[error("the token may hold only letters, digits and `-._~+/=` (it travels in an HTTP header)")]
    BadCharacter,
}

/// Why a token file could not be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TokenFileError {
    /// The file could not be opened or read.
    #[error("cannot read it: {0}")]
    Read(std::io::Error),
    /// Group or others have permissions on it.
    #[error(
        "mode {mode:04o}: group and others must have no access to a token file (run `chmod 600 {path}`)"
    )]
    TooPermissive {
        /// The file, as given.
        path: String,
        /// Its permission bits.
        mode: u32,
    },
    /// The text is not a token.
    #[error("{0}")]
    Format(#[from] TokenError),
}

impl ControlToken {
    /// The token `secret` (surrounding whitespace, such as a final newline, is not part of it).
    pub fn new(secret: &str) -> Result<Self, TokenError> {
        let secret = secret.trim();
        if secret.chars().count() < MIN_TOKEN_LEN {
            return Err(TokenError::TooShort {
                found: secret.chars().count(),
            });
        }
        if !secret.bytes().all(is_token_byte) {
            return Err(TokenError::BadCharacter);
        }
        Ok(ControlToken {
            digest: *blake3::hash(secret.as_bytes()).as_bytes(),
        })
    }

    /// The token in `path`, refusing a file that group or others have any permission on.
    pub fn from_file(path: &Path) -> Result<Self, TokenFileError> {
        let text = read_private(path, MAX_TOKEN_FILE).map_err(|e| match e {
            KeyFileError::TooPermissive { mode, .. } => TokenFileError::TooPermissive {
                path: path.display().to_string(),
                mode,
            },
            KeyFileError::Io { source, .. } => TokenFileError::Read(source),
            other => TokenFileError::Read(std::io::Error::other(other.to_string())),
        })?;
        Ok(ControlToken::new(&text)?)
    }

    /// Whether `presented` is this token, in time independent of where they differ.
    pub fn matches(&self, presented: &[u8]) -> bool {
        let presented = blake3::hash(presented);
        constant_time_eq::constant_time_eq_32(&self.digest, presented.as_bytes())
    }
}

/// RFC 6750 `b64token` characters.
fn is_token_byte(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b"-._~+/=".contains(&b)
}

/// What the control socket lets through.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum ControlAccess {
    /// Reads on loopback only; every change refused (403, saying how to configure a token).
    #[default]
    ReadOnly,
    /// Changes, and reads off loopback, need this bearer token.
    Token(ControlToken),
    /// Anyone who reaches the socket may change the network (`--control-insecure`).
    Insecure,
}

impl ControlAccess {
    /// `read-only`, `token` or `insecure`, as in the stats.
    pub fn as_str(&self) -> &'static str {
        match self {
            ControlAccess::ReadOnly => "read-only",
            ControlAccess::Token(_) => "token",
            ControlAccess::Insecure => "insecure",
        }
    }
}

/// Why a control request was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// No (or no well-formed) bearer token where one is needed: 401.
    MissingToken,
    /// A bearer token that is not the relay's: 403.
    WrongToken,
    /// A change, and the relay has no token to check it against: 403.
    NoTokenConfigured,
}

impl Refusal {
    /// The cause's name in stats, metrics and logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Refusal::MissingToken => "missing-token",
            Refusal::WrongToken => "wrong-token",
            Refusal::NoTokenConfigured => "no-token-configured",
        }
    }
}

/// One request as the decision sees it.
#[derive(Debug, Clone, Copy)]
pub struct Request<'a> {
    /// Any method but `GET` and `HEAD`.
    pub changes_state: bool,
    /// The values of every `Authorization` header of the request.
    pub authorization: &'a [&'a [u8]],
}

/// Whether `request` may go on, for a control socket with `access` bound to a loopback
/// address (`loopback`) or not.
pub fn decide(access: &ControlAccess, loopback: bool, request: Request<'_>) -> Result<(), Refusal> {
    let needs_token = request.changes_state || !loopback;
    if !needs_token {
        return Ok(());
    }
    match access {
        ControlAccess::Insecure => Ok(()),
        ControlAccess::ReadOnly => Err(Refusal::NoTokenConfigured),
        ControlAccess::Token(token) => match bearer(request.authorization) {
            None => Err(Refusal::MissingToken),
            Some(presented) if token.matches(presented) => Ok(()),
            Some(_) => Err(Refusal::WrongToken),
        },
    }
}

/// The token of the one `Authorization: Bearer TOKEN` header (scheme case-insensitive, RFC
/// 7235); `None` for no header, several, another scheme or an empty token.
fn bearer<'a>(values: &[&'a [u8]]) -> Option<&'a [u8]> {
    let [value] = values else { return None };
    let value = value.trim_ascii();
    let space = value.iter().position(|&b| b == b' ')?;
    let (scheme, rest) = value.split_at(space);
    let token = rest.trim_ascii();
    (scheme.eq_ignore_ascii_case(b"bearer") && !token.is_empty()).then_some(token)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    const SECRET: &str = "0123456789abcdef0123456789abcdef";

    fn request<'a>(changes_state: bool, authorization: &'a [&'a [u8]]) -> Request<'a> {
        Request {
            changes_state,
            authorization,
        }
    }

    /// (access, loopback, changes state, `Authorization` values, verdict)
    type Case<'a> = (
        &'a ControlAccess,
        bool,
        bool,
        &'a [&'a [u8]],
        Result<(), Refusal>,
    );

    #[test]
    fn every_access_mode_and_request_kind() {
        let token = ControlAccess::Token(ControlToken::new(SECRET).unwrap());
        let right = format!("Bearer {SECRET}");
        let right: &[&[u8]] = &[right.as_bytes()];
        let wrong: &[&[u8]] = &[b"Bearer 0123456789abcdef0123456789abcdee"];
        let none: &[&[u8]] = &[];
        use Refusal::*;
        let cases: &[Case<'_>] = &[
            (&token, true, false, none, Ok(())),
            (&token, true, true, none, Err(MissingToken)),
            (&token, true, true, wrong, Err(WrongToken)),
            (&token, true, true, right, Ok(())),
            (&token, false, false, none, Err(MissingToken)),
            (&token, false, false, wrong, Err(WrongToken)),
            (&token, false, false, right, Ok(())),
            (&ControlAccess::ReadOnly, true, false, none, Ok(())),
            (
                &ControlAccess::ReadOnly,
                true,
                true,
                right,
                Err(NoTokenConfigured),
            ),
            (
                &ControlAccess::ReadOnly,
                false,
                false,
                none,
                Err(NoTokenConfigured),
            ),
            (&ControlAccess::Insecure, true, true, none, Ok(())),
        ];
        for (i, &(access, loopback, changes, authorization, verdict)) in cases.iter().enumerate() {
            assert_eq!(
                decide(access, loopback, request(changes, authorization)),
                verdict,
                "case {i}"
            );
        }
    }

    #[test]
    fn only_one_well_formed_bearer_header_counts() {
        let token = ControlAccess::Token(ControlToken::new(SECRET).unwrap());
        let good = format!("bEaReR   {SECRET} ");
        assert_eq!(
            decide(&token, true, request(true, &[good.as_bytes()])),
            Ok(())
        );
        let right = format!("Bearer {SECRET}");
        for malformed in [
            vec![SECRET.as_bytes()],
            vec![b"Basic dXNlcjpwYXNz".as_slice()],
            vec![b"Bearer".as_slice()],
            vec![b"Bearer ".as_slice()],
            vec![right.as_bytes(), right.as_bytes()],
        ] {
            assert_eq!(
                decide(&token, true, request(true, &malformed)),
                Err(Refusal::MissingToken),
                "{malformed:?}"
            );
        }
    }

    #[test]
    fn tokens_are_checked_and_never_shown() {
        assert_eq!(
            ControlToken::new("short\n"),
            Err(TokenError::TooShort { found: 5 })
        );
        assert_eq!(
            ControlToken::new("0123456789abcdef 0123"),
            Err(TokenError::BadCharacter)
        );
        let token = ControlToken::new(&format!("  {SECRET}\n")).unwrap();
        assert!(token.matches(SECRET.as_bytes()));
        assert!(!token.matches(&SECRET.as_bytes()[1..]));
        assert!(!format!("{token:?}").contains("0123"));
    }

    #[cfg(unix)]
    #[test]
    fn a_token_file_must_be_private() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::Builder::new()
            .prefix("ncs-shell-token-")
            .tempdir()
            .unwrap();
        let path = dir.path().join("token");
        std::fs::write(&path, format!("{SECRET}\n")).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert!(
            ControlToken::from_file(&path)
                .unwrap()
                .matches(SECRET.as_bytes())
        );
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let error = ControlToken::from_file(&path).unwrap_err();
        assert!(
            matches!(error, TokenFileError::TooPermissive { mode: 0o644, .. }),
            "{error}"
        );
        assert!(error.to_string().contains("chmod 600"), "{error}");
        let missing = ControlToken::from_file(&dir.path().join("nope")).unwrap_err();
        assert!(matches!(missing, TokenFileError::Read(_)), "{missing}");
    }
}
