//! Bearer-token access to the gRPC services of fa-ddqn (the replay's `Replay`, the learner's
//! `Weights`): a shared secret for calls that change or take data (insert, sample, priority
//! updates, checkpoint, reset, weight fetches) and an optional read-only one for
//! inspection (info, items, histograms, the newest weight version). Health and reflection
//! stay open. Off unless a token is configured.
//!
//! Tokens come from the environment (`FA_DDQN_TOKEN`, `FA_DDQN_READ_TOKEN`) or from files
//! named in the `[auth]` section (`token_file`, `read_token_file`: a Compose secret or a
//! Kubernetes Secret mounted as a file), and travel as `authorization: Bearer <token>`.
//! The server keeps only their SHA-256 digests and compares digests, so the comparison's
//! time says nothing about the token. A missing or wrong token is UNAUTHENTICATED, the
//! read-only token on a write call PERMISSION_DENIED; either way the call does nothing.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tonic::metadata::{AsciiMetadataValue, MetadataMap};
use tonic::service::Interceptor;
use tonic::{Request, Status};

/// Environment variable holding the read-write token (over `auth.token_file`).
pub const TOKEN_ENV: &str = "FA_DDQN_TOKEN";
/// Environment variable holding the read-only token (over `auth.read_token_file`).
pub const READ_TOKEN_ENV: &str = "FA_DDQN_READ_TOKEN";
/// Longest token accepted, bytes (a token is a secret, not a payload).
pub const MAX_TOKEN_BYTES: usize = 4096;

/// The `[auth]` section: where the tokens are read from.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AuthConfig {
    /// File holding the read-write token (one line); `FA_DDQN_TOKEN` takes precedence.
    pub token_file: Option<PathBuf>,
    /// File holding the read-only token; `FA_DDQN_READ_TOKEN` takes precedence.
    pub read_token_file: Option<PathBuf>,
}

/// A token that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum AuthError {
    /// A token file could not be read.
    #[error("cannot read the token file `{path}`: {source}")]
    File {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A token is empty, too long or not printable ASCII (it must fit an HTTP header).
    #[error("{what}: {why}")]
    Invalid {
        /// Where it came from (the variable or the file).
        what: String,
        /// What is wrong with it.
        why: &'static str,
    },
    /// A read-only token without a read-write one would leave writes open.
    #[error(
        "a read-only token is configured but no read-write token (FA_DDQN_TOKEN or auth.token_file): writes would stay open"
    )]
    ReadOnlyAlone,
}

/// What a call needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Inspection: the read-only or the read-write token.
    Read,
    /// Changing or taking data: the read-write token.
    Write,
}

/// The resolved tokens of one process: what a server accepts and what a client sends.
#[derive(Clone, Default)]
pub struct Tokens {
    write: Option<Secret>,
    read: Option<Secret>,
}

/// A token with its SHA-256 digest, computed once: the server compares digests only.
#[derive(Clone)]
struct Secret {
    text: String,
    digest: [u8; 32],
}

impl Secret {
    fn new(text: String) -> Self {
        let digest = digest(text.as_bytes());
        Self { text, digest }
    }
}

impl std::fmt::Debug for Tokens {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tokens")
            .field("write", &self.write.as_ref().map(|_| "<set>"))
            .field("read", &self.read.as_ref().map(|_| "<set>"))
            .finish()
    }
}

fn checked(what: String, token: String) -> Result<String, AuthError> {
    let token = token.trim_end_matches(['\n', '\r']).to_owned();
    let why = if token.is_empty() {
        Some("is empty")
    } else if token.len() > MAX_TOKEN_BYTES {
        Some("is longer than 4096 bytes")
    } else if !token.bytes().all(|b| b.is_ascii_graphic()) {
        Some("must be printable ASCII without spaces (it travels in an HTTP header)")
    } else {
        None
    };
    match why {
        Some(why) => Err(AuthError::Invalid { what, why }),
        None => Ok(token),
    }
}

fn resolve(env: &str, file: Option<&Path>) -> Result<Option<String>, AuthError> {
    if let Ok(value) = std::env::var(env) {
        return checked(format!("the token in ${env}"), value).map(Some);
    }
    let Some(path) = file else { return Ok(None) };
    let text = std::fs::read_to_string(path).map_err(|source| AuthError::File {
        path: path.to_owned(),
        source,
    })?;
    checked(format!("the token in `{}`", path.display()), text).map(Some)
}

fn digest(token: &[u8]) -> [u8; 32] {
    Sha256::digest(token).into()
}

impl Tokens {
    /// Tokens given directly (tests, embedding).
    pub fn new(write: Option<String>, read: Option<String>) -> Result<Self, AuthError> {
        let write = write
            .map(|t| checked("the read-write token".into(), t))
            .transpose()?;
        let read = read
            .map(|t| checked("the read-only token".into(), t))
            .transpose()?;
        if read.is_some() && write.is_none() {
            return Err(AuthError::ReadOnlyAlone);
        }
        Ok(Self {
            write: write.map(Secret::new),
            read: read.map(Secret::new),
        })
    }

    /// The tokens of `config` and the environment (the variables win over the files).
    pub fn from_config(config: &AuthConfig) -> Result<Self, AuthError> {
        Self::new(
            resolve(TOKEN_ENV, config.token_file.as_deref())?,
            resolve(READ_TOKEN_ENV, config.read_token_file.as_deref())?,
        )
    }

    /// Whether calls need a token at all.
    pub fn required(&self) -> bool {
        self.write.is_some()
    }

    /// Lets the call through when its `authorization` header carries a token good for
    /// `access`; otherwise the status to answer with.
    pub fn check(&self, metadata: &MetadataMap, access: Access) -> Result<(), Status> {
        let Some(write) = &self.write else {
            return Ok(());
        };
        let given = metadata
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .ok_or_else(|| {
                Status::unauthenticated(
                    "this server requires `authorization: Bearer <token>` (FA_DDQN_TOKEN)",
                )
            })?;
        let given = digest(given.as_bytes());
        if given == write.digest {
            return Ok(());
        }
        if self.read.as_ref().is_some_and(|r| given == r.digest) {
            return match access {
                Access::Read => Ok(()),
                Access::Write => Err(Status::permission_denied(
                    "the read-only token allows inspection only; this call needs the read-write token",
                )),
            };
        }
        Err(Status::unauthenticated("wrong token"))
    }

    /// Checks `request` (see [`check`](Self::check)).
    #[allow(clippy::result_large_err)] // tonic's Status, as every handler returns it
    pub fn admit<T>(&self, request: &Request<T>, access: Access) -> Result<(), Status> {
        self.check(request.metadata(), access)
    }

    /// What a client of these tokens sends: the read-write token, or with `read_only` the
    /// read-only one where there is one.
    pub fn client(&self, read_only: bool) -> BearerToken {
        let token = match (read_only, &self.read) {
            (true, Some(read)) => Some(read),
            _ => self.write.as_ref(),
        };
        // Tokens are checked to be printable ASCII when read, so the header value builds.
        BearerToken(
            token.and_then(|t| AsciiMetadataValue::try_from(format!("Bearer {}", t.text)).ok()),
        )
    }
}

/// The token a command-line client sends: with `read_only`, `$FA_DDQN_READ_TOKEN` where
/// set; else `$FA_DDQN_TOKEN`; else the token in `file`; else none.
pub fn client_token(read_only: bool, file: Option<&Path>) -> Result<BearerToken, AuthError> {
    let read = match read_only {
        true => resolve(READ_TOKEN_ENV, None)?,
        false => None,
    };
    let token = match read {
        Some(token) => Some(token),
        None => resolve(TOKEN_ENV, file)?,
    };
    Ok(Tokens {
        write: token.map(Secret::new),
        read: None,
    }
    .client(false))
}

/// A client interceptor that adds `authorization: Bearer <token>` to every call (nothing
/// when no token is configured).
#[derive(Clone, Default)]
pub struct BearerToken(Option<AsciiMetadataValue>);

impl std::fmt::Debug for BearerToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let shown = if self.0.is_some() { "<set>" } else { "<none>" };
        f.debug_tuple("BearerToken").field(&shown).finish()
    }
}

impl Interceptor for BearerToken {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        if let Some(value) = &self.0 {
            request
                .metadata_mut()
                .insert("authorization", value.clone());
        }
        Ok(request)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn call(token: Option<&str>) -> MetadataMap {
        let mut request = Request::new(());
        let mut interceptor = match token {
            Some(t) => Tokens::new(Some(t.into()), None).unwrap().client(false),
            None => BearerToken::default(),
        };
        request = interceptor.call(request).unwrap();
        request.metadata().clone()
    }

    #[test]
    fn tokens_admit_by_access_and_refuse_with_precise_codes() {
        let tokens = Tokens::new(Some("s3cret".into()), Some("look".into())).unwrap();
        assert!(tokens.check(&call(Some("s3cret")), Access::Write).is_ok());
        assert!(tokens.check(&call(Some("look")), Access::Read).is_ok());
        let denied = tokens
            .check(&call(Some("look")), Access::Write)
            .unwrap_err();
        assert_eq!(denied.code(), tonic::Code::PermissionDenied);
        for bad in [None, Some("wrong"), Some("s3cret2")] {
            let status = tokens.check(&call(bad), Access::Read).unwrap_err();
            assert_eq!(status.code(), tonic::Code::Unauthenticated, "{bad:?}");
        }
        // Off: everything passes.
        assert!(Tokens::default().check(&call(None), Access::Write).is_ok());
    }

    #[test]
    fn bad_tokens_are_refused_when_read() {
        assert!(matches!(
            Tokens::new(None, Some("look".into())),
            Err(AuthError::ReadOnlyAlone)
        ));
        for bad in ["", "two words", "ünïcode", &"x".repeat(MAX_TOKEN_BYTES + 1)] {
            let err = Tokens::new(Some(bad.into()), None).unwrap_err();
            assert!(matches!(err, AuthError::Invalid { .. }), "{bad:?}: {err}");
        }
        // A file's trailing newline is not part of the token.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("token");
        std::fs::write(&path, "s3cret\n").unwrap();
        let from_file = resolve("FA_DDQN_TEST_UNSET_TOKEN", Some(&path)).unwrap();
        assert_eq!(from_file.as_deref(), Some("s3cret"));
        let missing = resolve("FA_DDQN_TEST_UNSET_TOKEN", Some(&dir.path().join("none")));
        assert!(matches!(missing, Err(AuthError::File { .. })));
    }
}
