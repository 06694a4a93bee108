//! How a client reaches a gRPC server of this project, and the Unix socket a server may
//! listen on beside its TCP port.
//!
//! An address is an `http://` or `https://` URL (TCP, TLS as [`endpoint`] makes it), or
//! `unix:PATH`: a Unix-domain socket of a server on this host (`fa-ddqn replay serve
//! --unix-socket PATH`). Loopback TCP runs every byte through the IP stack (and whatever
//! netfilter rules the host has); a Unix socket hands it from one process to the other, which
//! on a same-host learner is most of what sampling costs. A socket is plaintext: the file's
//! permissions guard it (and bearer tokens, which apply as on TCP), so a `unix:` address with
//! TLS configured is refused rather than silently sent in the clear.

use std::path::{Path, PathBuf};
use std::time::Duration;

use hyper_util::rt::TokioIo;
use tonic::transport::{Channel, Endpoint};

use crate::tls::{Tls, TlsError, endpoint};

/// The scheme of a Unix-socket address: `unix:PATH` (`unix:///abs/path` as gRPC writes it is
/// read as `/abs/path`).
pub const UNIX_SCHEME: &str = "unix:";

/// The longest path a Unix socket may have, in bytes: `sun_path` holds 108 with the
/// terminating NUL.
pub const UNIX_SOCKET_PATH_MAX: usize = 107;

/// Bytes a Unix socket buffers for sending (`SO_SNDBUF`, which bounds what is in flight on
/// an `AF_UNIX` stream): the default of 208 KiB holds a 30th of a sampled batch, and a
/// sender waits on its reader every few hundred kilobytes. The kernel caps it at
/// `net.core.wmem_max`.
const UNIX_SOCKET_BUFFER: usize = 4 << 20;

/// Sizes `stream`'s send buffer ([`UNIX_SOCKET_BUFFER`]); a refusal costs speed only.
pub(crate) fn size_buffer(stream: &tokio::net::UnixStream) {
    if let Err(e) = socket2::SockRef::from(stream).set_send_buffer_size(UNIX_SOCKET_BUFFER) {
        tracing::warn!(error = %e, "cannot size a Unix socket's send buffer");
    }
}

/// A server address as a client dials it: [`dial`]'s answer.
#[derive(Debug, Clone)]
pub struct Dial {
    endpoint: Endpoint,
    /// The socket, for a `unix:` address.
    socket: Option<PathBuf>,
}

/// The connection to `url` (see the module's documentation for the forms), with the HTTP/2
/// settings of [`endpoint`]. Nothing is connected yet.
pub fn dial(url: &str, tls: Option<&Tls>) -> Result<Dial, TlsError> {
    let Some(path) = unix_socket_of(url) else {
        return Ok(Dial {
            endpoint: endpoint(url, tls)?,
            socket: None,
        });
    };
    if tls.is_some() {
        return Err(TlsError::UnixSocketWithTls {
            url: url.to_owned(),
        });
    }
    if path.as_os_str().is_empty() {
        return Err(TlsError::EmptyUnixSocket {
            url: url.to_owned(),
        });
    }
    // The URI only names the HTTP/2 authority; the connector below ignores it.
    Ok(Dial {
        endpoint: endpoint("http://localhost", None)?,
        socket: Some(path),
    })
}

/// The address a client dials for the socket at `path`: `unix:PATH`.
pub fn unix_address(path: &Path) -> String {
    format!("{UNIX_SCHEME}{}", path.display())
}

/// The socket's path of a `unix:` address; `None` for anything else.
pub fn unix_socket_of(url: &str) -> Option<PathBuf> {
    let rest = url.strip_prefix(UNIX_SCHEME)?;
    // `unix:///abs` (gRPC's URI form) and `unix:/abs` both name `/abs`.
    let path = rest.strip_prefix("//").unwrap_or(rest);
    Some(PathBuf::from(path))
}

impl Dial {
    /// How long connecting may take.
    pub fn connect_timeout(mut self, timeout: Duration) -> Self {
        self.endpoint = self.endpoint.connect_timeout(timeout);
        self
    }

    /// How long each call may take.
    pub fn timeout(mut self, timeout: Duration) -> Self {
        self.endpoint = self.endpoint.timeout(timeout);
        self
    }

    /// The address as dialled, for messages: the URL (`https://` with TLS), or `unix:PATH`.
    pub fn address(&self) -> String {
        match &self.socket {
            Some(path) => unix_address(path),
            None => self
                .endpoint
                .uri()
                .to_string()
                .trim_end_matches('/')
                .to_owned(),
        }
    }

    /// Connects now.
    pub async fn connect(self) -> Result<Channel, tonic::transport::Error> {
        match self.socket {
            None => self.endpoint.connect().await,
            Some(path) => {
                self.endpoint
                    .connect_with_connector(unix_connector(path))
                    .await
            }
        }
    }

    /// A channel that connects on its first call (and again after a failure).
    pub fn connect_lazy(self) -> Channel {
        match self.socket {
            None => self.endpoint.connect_lazy(),
            Some(path) => self
                .endpoint
                .connect_with_connector_lazy(unix_connector(path)),
        }
    }
}

/// A connector that opens `path` whatever URI it is asked for.
fn unix_connector(
    path: PathBuf,
) -> impl tower::Service<
    tonic::codegen::http::Uri,
    Response = TokioIo<tokio::net::UnixStream>,
    Error = std::io::Error,
    Future = impl Future<Output = std::io::Result<TokioIo<tokio::net::UnixStream>>> + Send,
> + Send
+ Clone
+ 'static {
    tower::service_fn(move |_: tonic::codegen::http::Uri| {
        let path = path.clone();
        async move {
            let stream = tokio::net::UnixStream::connect(path).await?;
            size_buffer(&stream);
            Ok(TokioIo::new(stream))
        }
    })
}

/// A Unix socket a server listens on; the file goes when this does.
#[derive(Debug)]
pub struct UnixSocket {
    listener: Option<tokio::net::UnixListener>,
    path: PathBuf,
}

/// Why a Unix socket could not be listened on.
#[derive(Debug, thiserror::Error)]
pub enum UnixSocketError {
    /// Something that is not a socket is in the way.
    #[error(
        "cannot listen on `{path}`: it exists and is not a socket (remove it or pick another path)"
    )]
    NotASocket {
        /// The path.
        path: PathBuf,
    },
    /// Another server answers on it.
    #[error("cannot listen on `{path}`: another server is listening on it")]
    InUse {
        /// The path.
        path: PathBuf,
    },
    /// The path is longer than a socket's address holds.
    #[error(
        "cannot listen on `{path}`: {len} bytes, and a socket's path holds at most {max} \
         (pick a shorter one, or a relative one)",
        max = UNIX_SOCKET_PATH_MAX
    )]
    TooLong {
        /// The path.
        path: PathBuf,
        /// Its length in bytes.
        len: usize,
    },
    /// The operating system refused.
    #[error("cannot listen on `{path}`: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

impl UnixSocket {
    /// Listens on `path`. A socket left there by a server that is gone (nothing answers on
    /// it) is replaced; one that answers, or a file that is not a socket, is an error.
    /// Needs a Tokio runtime.
    pub fn bind(path: &Path) -> Result<Self, UnixSocketError> {
        use std::os::unix::fs::FileTypeExt as _;
        let io = |source| UnixSocketError::Io {
            path: path.to_owned(),
            source,
        };
        let len = path.as_os_str().len();
        if len > UNIX_SOCKET_PATH_MAX {
            return Err(UnixSocketError::TooLong {
                path: path.to_owned(),
                len,
            });
        }
        match std::fs::symlink_metadata(path) {
            Ok(meta) if !meta.file_type().is_socket() => {
                return Err(UnixSocketError::NotASocket {
                    path: path.to_owned(),
                });
            }
            Ok(_) => {
                if std::os::unix::net::UnixStream::connect(path).is_ok() {
                    return Err(UnixSocketError::InUse {
                        path: path.to_owned(),
                    });
                }
                std::fs::remove_file(path).map_err(io)?;
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(io(e)),
        }
        let listener = tokio::net::UnixListener::bind(path).map_err(io)?;
        Ok(Self {
            listener: Some(listener),
            path: path.to_owned(),
        })
    }

    /// The socket's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The listener, once (the server takes it; the file stays until `self` goes).
    pub(crate) fn take_listener(&mut self) -> Option<tokio::net::UnixListener> {
        self.listener.take()
    }
}

impl Drop for UnixSocket {
    fn drop(&mut self) {
        if let Err(e) = std::fs::remove_file(&self.path)
            && e.kind() != std::io::ErrorKind::NotFound
        {
            tracing::warn!(path = %self.path.display(), error = %e, "cannot remove the Unix socket");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unix_addresses_name_their_socket_and_others_none() {
        assert_eq!(
            unix_socket_of("unix:/run/fa/replay.sock"),
            Some(PathBuf::from("/run/fa/replay.sock"))
        );
        assert_eq!(
            unix_socket_of("unix:///run/fa/replay.sock"),
            Some(PathBuf::from("/run/fa/replay.sock"))
        );
        assert_eq!(
            unix_socket_of("unix:replay.sock"),
            Some(PathBuf::from("replay.sock"))
        );
        assert_eq!(unix_socket_of("http://127.0.0.1:50051"), None);
        assert_eq!(unix_socket_of("https://replay:50051"), None);
    }

    #[test]
    fn a_unix_address_is_dialled_as_written_and_refused_with_tls_or_without_a_path() {
        let d = dial("unix:/tmp/r.sock", None).unwrap();
        assert_eq!(d.address(), "unix:/tmp/r.sock");
        assert_eq!(
            dial("http://127.0.0.1:1", None).unwrap().address(),
            "http://127.0.0.1:1"
        );
        let e = dial("unix:", None).unwrap_err().to_string();
        assert!(e.contains("`unix:`") && e.contains("unix:PATH"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        crate::tls::generate(dir.path(), &[], 1).unwrap();
        let tls = Tls::from_config(&crate::tls::TlsConfig::in_dir(dir.path()))
            .unwrap()
            .unwrap();
        let e = dial("unix:/tmp/r.sock", Some(&tls))
            .unwrap_err()
            .to_string();
        assert!(e.contains("unix:/tmp/r.sock") && e.contains("TLS"), "{e}");
    }

    #[tokio::test]
    async fn a_socket_is_refused_over_a_file_or_a_live_server_and_replaces_a_dead_one() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("plain");
        std::fs::write(&file, b"x").unwrap();
        let e = UnixSocket::bind(&file).unwrap_err();
        assert!(matches!(e, UnixSocketError::NotASocket { .. }), "{e}");
        assert_eq!(
            std::fs::read(&file).unwrap(),
            b"x",
            "the file is left alone"
        );

        let path = dir.path().join("r.sock");
        let live = UnixSocket::bind(&path).unwrap();
        let e = UnixSocket::bind(&path).unwrap_err();
        assert!(matches!(e, UnixSocketError::InUse { .. }), "{e}");
        // A socket whose server is gone (its file left behind) is replaced.
        let dead = std::os::unix::net::UnixListener::bind(dir.path().join("dead.sock")).unwrap();
        drop(dead);
        let replaced = UnixSocket::bind(&dir.path().join("dead.sock")).unwrap();
        assert_eq!(replaced.path(), dir.path().join("dead.sock"));
        drop(live);
        assert!(!path.exists(), "the socket's file goes with it");

        let long = dir.path().join("s".repeat(UNIX_SOCKET_PATH_MAX));
        let e = UnixSocket::bind(&long).unwrap_err();
        assert!(
            matches!(e, UnixSocketError::TooLong { len, .. } if len > UNIX_SOCKET_PATH_MAX),
            "{e}"
        );
        assert!(e.to_string().contains("holds at most 107"), "{e}");
    }
}
