//! TLS of the gRPC services of fa-ddqn (the replay's `Replay`, the learner's `Weights`,
//! health and reflection beside them), through rustls with the ring provider.
//!
//! The `[tls]` section names PEM files: this process's certificate and key (`cert_file`,
//! `key_file`), which a server presents and a client shows when the server asks for one,
//! and the CA (`ca_file`) that a client checks the server's certificate against and that a
//! server with `require_client_cert` checks clients' certificates against (mutual TLS).
//! Off unless a file is named; `--tls-dir DIR` (or `FA_DDQN_TLS_DIR`) names the three files
//! that [`generate`] writes into `DIR`. With TLS on, every connection the process makes is
//! TLS, whatever the URL's scheme (`http://` is taken as `https://`, so one config serves
//! both ways), and the name checked is the URL's host unless `tls.server_name` says
//! otherwise. An `https://` URL without TLS configured is refused: there is no system trust
//! store to fall back on here.
//!
//! [`generate`] writes a CA and one certificate, valid for both server and client
//! authentication, for the names every deployment of this project uses (`localhost`,
//! `127.0.0.1`, `::1`, `replay`, `learner`) and any others given: `fa-ddqn tls generate`
//! and the tests use it.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity, ServerTlsConfig};

use fa_ddqn_check::{InvalidField, in_range, require};

/// Environment variable naming a directory written by [`generate`] (as `--tls-dir`).
pub const TLS_DIR_ENV: &str = "FA_DDQN_TLS_DIR";
/// The CA certificate's file name in a TLS directory.
pub const CA_FILE: &str = "ca.pem";
/// The certificate's file name in a TLS directory.
pub const CERT_FILE: &str = "cert.pem";
/// The private key's file name in a TLS directory.
pub const KEY_FILE: &str = "key.pem";
/// The names every generated certificate carries: loopback, and the service names of
/// `deploy/` (Compose services and Kubernetes Services).
pub const DEFAULT_NAMES: [&str; 5] = ["localhost", "127.0.0.1", "::1", "replay", "learner"];
/// Largest PEM file read, bytes (a certificate chain, not a payload).
const MAX_PEM_BYTES: u64 = 1 << 20;

/// The `[tls]` section: where the PEM files are (off unless one is named).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TlsConfig {
    /// This process's certificate chain (PEM): a server presents it, a client shows it when
    /// the server requires client certificates.
    pub cert_file: Option<PathBuf>,
    /// The private key of `cert_file` (PEM, PKCS#8, SEC1 or PKCS#1).
    pub key_file: Option<PathBuf>,
    /// The CA certificate(s) (PEM) that servers' certificates, and with
    /// `require_client_cert` clients' certificates, must chain to.
    pub ca_file: Option<PathBuf>,
    /// A server refuses clients without a certificate signed by `ca_file` (mutual TLS).
    pub require_client_cert: bool,
    /// The name a client checks the server's certificate for (default: the URL's host).
    pub server_name: Option<String>,
}

impl TlsConfig {
    /// The files [`generate`] writes into `dir`.
    pub fn in_dir(dir: &Path) -> Self {
        Self {
            cert_file: Some(dir.join(CERT_FILE)),
            key_file: Some(dir.join(KEY_FILE)),
            ca_file: Some(dir.join(CA_FILE)),
            ..Self::default()
        }
    }

    /// Points the three files at `dir` (the `--tls-dir` flag), keeping the other settings.
    pub fn use_dir(&mut self, dir: &Path) {
        let files = Self::in_dir(dir);
        self.cert_file = files.cert_file;
        self.key_file = files.key_file;
        self.ca_file = files.ca_file;
    }

    /// Whether TLS is on (a file is named).
    pub fn enabled(&self) -> bool {
        self.cert_file.is_some() || self.key_file.is_some() || self.ca_file.is_some()
    }

    /// Refuses settings that cannot work: a certificate without its key (or a key without
    /// its certificate), client certificates required with no CA to check them, or a server
    /// name with TLS off.
    pub fn validate(&self) -> Result<(), InvalidField> {
        require(
            self.cert_file.is_some() == self.key_file.is_some(),
            "tls.key_file",
            "tls.cert_file and tls.key_file go together (the certificate and its private key)",
        )?;
        require(
            !self.require_client_cert || self.ca_file.is_some(),
            "tls.require_client_cert",
            "needs tls.ca_file, the CA that client certificates must chain to",
        )?;
        require(
            self.server_name.is_none() || self.enabled(),
            "tls.server_name",
            "is set but TLS is off (name tls.ca_file, or --tls-dir)",
        )?;
        if let Some(name) = &self.server_name {
            require(
                !name.is_empty() && name.len() <= 253,
                "tls.server_name",
                "must be a host name or IP address of 1 to 253 characters",
            )?;
        }
        Ok(())
    }
}

/// TLS settings that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// A setting is wrong.
    #[error("{0}")]
    Config(InvalidField),
    /// A PEM file could not be read.
    #[error("cannot read {what} `{path}`: {source}")]
    File {
        /// Which file (`tls.ca_file`…).
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A PEM file does not hold what it should.
    #[error("{what} `{path}` {why}")]
    Pem {
        /// Which file.
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// A server was asked to serve TLS without a certificate.
    #[error(
        "serving TLS needs this server's certificate and key: set tls.cert_file and tls.key_file (or --tls-dir)"
    )]
    NoIdentity,
    /// A client without TLS settings was given an `https://` URL.
    #[error(
        "`{url}` asks for TLS but TLS is not configured: set tls.ca_file (or --tls-dir), or use http://"
    )]
    HttpsWithoutTls {
        /// The URL.
        url: String,
    },
    /// A Unix socket cannot carry TLS (a same-host socket is guarded by its file's
    /// permissions and the tokens).
    #[error(
        "`{url}` is a Unix socket, which is plaintext, but TLS is configured: dial the server's https:// address, or drop the TLS settings for this client"
    )]
    UnixSocketWithTls {
        /// The address.
        url: String,
    },
    /// A `unix:` address without a path.
    #[error("`{url}` names no socket: write unix:PATH")]
    EmptyUnixSocket {
        /// The address.
        url: String,
    },
    /// A URL that is not one.
    #[error("bad URL `{url}`: {source}")]
    Url {
        /// The URL.
        url: String,
        /// Why.
        source: tonic::transport::Error,
    },
    /// tonic refused the TLS settings.
    #[error("TLS settings for `{url}`: {source}")]
    Transport {
        /// The URL (or the listening address).
        url: String,
        /// Why.
        source: tonic::transport::Error,
    },
    /// Certificates could not be generated or written.
    #[error("generating certificates: {0}")]
    Generate(String),
}

impl From<InvalidField> for TlsError {
    fn from(e: InvalidField) -> Self {
        Self::Config(e)
    }
}

/// The TLS material of one process, read and checked once.
#[derive(Clone)]
pub struct Tls {
    identity: Option<Identity>,
    ca: Option<Certificate>,
    require_client_cert: bool,
    server_name: Option<String>,
}

impl std::fmt::Debug for Tls {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tls")
            .field("identity", &self.identity.is_some())
            .field("ca", &self.ca.is_some())
            .field("require_client_cert", &self.require_client_cert)
            .field("server_name", &self.server_name)
            .finish()
    }
}

fn read_pem(what: &'static str, path: &Path, marker: &str) -> Result<Vec<u8>, TlsError> {
    let file_error = |source| TlsError::File {
        what,
        path: path.to_owned(),
        source,
    };
    let size = std::fs::metadata(path).map_err(file_error)?.len();
    if size > MAX_PEM_BYTES {
        return Err(TlsError::Pem {
            what,
            path: path.to_owned(),
            why: format!(
                "is {size} bytes, more than a PEM file of certificates or a key can be (1 MiB)"
            ),
        });
    }
    let bytes = std::fs::read(path).map_err(file_error)?;
    let text = String::from_utf8_lossy(&bytes);
    if !text.contains("-----BEGIN ") || !text.contains(marker) {
        return Err(TlsError::Pem {
            what,
            path: path.to_owned(),
            why: format!("holds no PEM block ending `{marker}`"),
        });
    }
    Ok(bytes)
}

impl Tls {
    /// Reads the files of `config`; `None` when TLS is off.
    pub fn from_config(config: &TlsConfig) -> Result<Option<Self>, TlsError> {
        config.validate()?;
        if !config.enabled() {
            return Ok(None);
        }
        let identity = match (&config.cert_file, &config.key_file) {
            (Some(cert), Some(key)) => Some(Identity::from_pem(
                read_pem("tls.cert_file", cert, "CERTIFICATE-----")?,
                read_pem("tls.key_file", key, "PRIVATE KEY-----")?,
            )),
            _ => None,
        };
        let ca = config
            .ca_file
            .as_deref()
            .map(|ca| read_pem("tls.ca_file", ca, "CERTIFICATE-----").map(Certificate::from_pem))
            .transpose()?;
        Ok(Some(Self {
            identity,
            ca,
            require_client_cert: config.require_client_cert,
            server_name: config.server_name.clone(),
        }))
    }

    /// Whether this process has a certificate to present.
    pub fn has_identity(&self) -> bool {
        self.identity.is_some()
    }

    /// Whether servers demand client certificates.
    pub fn requires_client_cert(&self) -> bool {
        self.require_client_cert
    }

    /// The server side: this process's certificate and, with `require_client_cert`, the CA
    /// that clients' certificates must chain to.
    pub fn server(&self) -> Result<ServerTlsConfig, TlsError> {
        let identity = self.identity.clone().ok_or(TlsError::NoIdentity)?;
        let mut config = ServerTlsConfig::new().identity(identity);
        if self.require_client_cert
            && let Some(ca) = &self.ca
        {
            config = config.client_ca_root(ca.clone());
        }
        Ok(config)
    }

    /// The client side: the CA the server must chain to, and this process's certificate.
    fn client(&self) -> ClientTlsConfig {
        let mut config = ClientTlsConfig::new();
        if let Some(ca) = &self.ca {
            config = config.ca_certificate(ca.clone());
        }
        if let Some(identity) = &self.identity {
            config = config.identity(identity.clone());
        }
        if let Some(name) = &self.server_name {
            config = config.domain_name(name.clone());
        }
        config
    }
}

/// HTTP/2 flow-control windows of every server and client here, sized for messages of
/// several transitions of about 0.7 MB each: with h2's defaults (64 KiB on a server, 2 MiB
/// per stream on a client) a sampled batch waits for a window update every few frames.
const HTTP2_STREAM_WINDOW: u32 = 8 << 20;
const HTTP2_CONNECTION_WINDOW: u32 = 32 << 20;
/// The largest HTTP/2 frame a peer may send us (h2's default is 16 KiB: 45 frames, each
/// with its own header and wake-up, per transition).
const HTTP2_MAX_FRAME: u32 = 1 << 20;

/// The HTTP response of every service.
type HttpResponse = tonic::codegen::http::Response<tonic::body::Body>;

/// What [`server_builder`] returns: tonic's server with [`rewrite_oversize_status`]
/// as its one layer.
pub type ServerBuilder = tonic::transport::Server<
    tower::layer::util::Stack<
        tower::util::MapResponseLayer<fn(HttpResponse) -> HttpResponse>,
        tower::layer::util::Identity,
    >,
>;

/// tonic answers a unary request over a service's decoding limit, before any handler sees
/// it, with OUT_OF_RANGE ("Error, decoded message length too large: …"); gRPC's code for a
/// message too large is RESOURCE_EXHAUSTED, which every other bound of these services also
/// answers. That answer is a trailers-only response (the status in its headers): this
/// rewrites its code and keeps tonic's message. Streamed requests fail inside the handler,
/// whose status travels in the trailers, so the handler maps them itself (`service.rs`,
/// `oversize_as_resource_exhausted`); a handler's own OUT_OF_RANGE (none today) would not
/// match the message and stays.
pub fn rewrite_oversize_status(mut response: HttpResponse) -> HttpResponse {
    let headers = response.headers_mut();
    if let Some(status) = tonic::Status::from_header_map(headers)
        && status.code() == tonic::Code::OutOfRange
        && status.message().contains("message length too large")
    {
        let rewritten =
            tonic::Status::resource_exhausted(format!("request too large: {}", status.message()));
        if rewritten.add_header(headers).is_err() {
            tracing::warn!(
                message = status.message(),
                "could not rewrite an oversize status"
            );
        }
    }
    response
}

/// A server builder speaking TLS with `tls` (plaintext without), with the HTTP/2 settings
/// above and [`rewrite_oversize_status`]: what the replay server, the learner's
/// weight service and the policy service all start from.
pub fn server_builder(tls: Option<&Tls>) -> Result<ServerBuilder, TlsError> {
    let rewrite: fn(HttpResponse) -> HttpResponse = rewrite_oversize_status;
    let builder = tonic::transport::Server::builder()
        .initial_stream_window_size(HTTP2_STREAM_WINDOW)
        .initial_connection_window_size(HTTP2_CONNECTION_WINDOW)
        .max_frame_size(HTTP2_MAX_FRAME)
        .layer(tower::util::MapResponseLayer::new(rewrite));
    match tls {
        None => Ok(builder),
        Some(tls) => builder
            .tls_config(tls.server()?)
            .map_err(|source| TlsError::Transport {
                url: "this server".into(),
                source,
            }),
    }
}

/// How a server with `tls` talks, for its log line: `off`, `on` or `mutual`.
pub fn tls_mode(tls: Option<&Tls>) -> &'static str {
    match tls {
        None => "off",
        Some(t) if t.require_client_cert => "mutual",
        Some(_) => "on",
    }
}

/// The endpoint of `url`: with `tls`, TLS with this process's settings (an `http://` URL is
/// taken as `https://`); without, plain (an `https://` URL is refused). It has the servers'
/// HTTP/2 windows and frame size, and sends small control frames at once (TCP_NODELAY).
pub fn endpoint(url: &str, tls: Option<&Tls>) -> Result<Endpoint, TlsError> {
    Ok(plain_or_tls_endpoint(url, tls)?
        .initial_stream_window_size(HTTP2_STREAM_WINDOW)
        .initial_connection_window_size(HTTP2_CONNECTION_WINDOW)
        .max_frame_size(HTTP2_MAX_FRAME)
        .tcp_nodelay(true))
}

fn plain_or_tls_endpoint(url: &str, tls: Option<&Tls>) -> Result<Endpoint, TlsError> {
    let bad_url = |source| TlsError::Url {
        url: url.to_owned(),
        source,
    };
    match tls {
        None => {
            if url.starts_with("https://") {
                return Err(TlsError::HttpsWithoutTls {
                    url: url.to_owned(),
                });
            }
            Endpoint::from_shared(url.to_owned()).map_err(bad_url)
        }
        Some(tls) => {
            let secure = match url.strip_prefix("http://") {
                Some(rest) => format!("https://{rest}"),
                None => url.to_owned(),
            };
            Endpoint::from_shared(secure)
                .map_err(bad_url)?
                .tls_config(tls.client())
                .map_err(|source| TlsError::Transport {
                    url: url.to_owned(),
                    source,
                })
        }
    }
}

/// What [`generate`] wrote.
#[derive(Debug, Clone)]
pub struct Generated {
    /// The CA certificate (`ca.pem`).
    pub ca: PathBuf,
    /// The certificate for every role (`cert.pem`).
    pub cert: PathBuf,
    /// Its private key (`key.pem`, readable by the owner only).
    pub key: PathBuf,
    /// The names the certificate is valid for.
    pub names: Vec<String>,
}

/// Writes a new CA (`ca.pem`; its key is not kept, so nothing else can be signed with it)
/// and one certificate with its key (`cert.pem`, `key.pem`) valid for `days` days for
/// [`DEFAULT_NAMES`] and `extra_names`, usable by servers and clients alike. Refuses to
/// overwrite existing files.
pub fn generate(dir: &Path, extra_names: &[String], days: u32) -> Result<Generated, TlsError> {
    use rcgen::{
        BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer,
        KeyPair, KeyUsagePurpose,
    };
    let fail = |e: rcgen::Error| TlsError::Generate(e.to_string());
    in_range("days", days, 1, 3650)?;
    let mut names: Vec<String> = DEFAULT_NAMES.iter().map(|s| s.to_string()).collect();
    for name in extra_names {
        if !names.contains(name) {
            names.push(name.clone());
        }
    }
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_err(|e| TlsError::Generate(format!("the clock is before 1970: {e}")))?
        .as_secs();
    let not_before = time::OffsetDateTime::from_unix_timestamp(now as i64 - 3600)
        .map_err(|e| TlsError::Generate(e.to_string()))?;
    let not_after = not_before + time::Duration::days(i64::from(days));

    let ca_key = KeyPair::generate().map_err(fail)?;
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).map_err(fail)?;
    ca_params
        .distinguished_name
        .push(DnType::CommonName, "fa-ddqn CA");
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca_params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    ca_params.not_before = not_before;
    ca_params.not_after = not_after;
    let ca_cert = ca_params.self_signed(&ca_key).map_err(fail)?;
    let issuer = Issuer::new(ca_params, ca_key);

    let key = KeyPair::generate().map_err(fail)?;
    let mut params = CertificateParams::new(names.clone()).map_err(fail)?;
    params
        .distinguished_name
        .push(DnType::CommonName, "fa-ddqn");
    params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    params.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    params.not_before = not_before;
    params.not_after = not_after;
    let cert = params.signed_by(&key, &issuer).map_err(fail)?;

    let written = Generated {
        ca: dir.join(CA_FILE),
        cert: dir.join(CERT_FILE),
        key: dir.join(KEY_FILE),
        names,
    };
    let io = |path: &Path| {
        let path = path.to_owned();
        move |e: std::io::Error| TlsError::Generate(format!("`{}`: {e}", path.display()))
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    for (path, text, private) in [
        (&written.ca, ca_cert.pem(), false),
        (&written.cert, cert.pem(), false),
        (&written.key, key.serialize_pem(), true),
    ] {
        write_new(path, text.as_bytes(), private).map_err(io(path))?;
    }
    Ok(written)
}

/// Creates `path` (never overwriting), owner-only when `private`.
fn write_new(path: &Path, bytes: &[u8], private: bool) -> std::io::Result<()> {
    use std::io::Write;
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(if private { 0o600 } else { 0o644 });
    }
    let mut file = options.open(path)?;
    file.write_all(bytes)?;
    file.sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn off_without_files_and_refused_half_configured() {
        assert!(Tls::from_config(&TlsConfig::default()).unwrap().is_none());
        let half = TlsConfig {
            cert_file: Some("c.pem".into()),
            ..TlsConfig::default()
        };
        let e = half.validate().unwrap_err();
        assert_eq!(e.field, "tls.key_file");
        let mtls = TlsConfig {
            require_client_cert: true,
            ..TlsConfig::default()
        };
        assert_eq!(
            mtls.validate().unwrap_err().field,
            "tls.require_client_cert"
        );
        let named = TlsConfig {
            server_name: Some("replay".into()),
            ..TlsConfig::default()
        };
        assert_eq!(named.validate().unwrap_err().field, "tls.server_name");
    }

    #[test]
    fn generated_files_load_and_are_not_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        let made = generate(dir.path(), &["gpu-box".into()], 30).unwrap();
        assert!(made.names.iter().any(|n| n == "gpu-box"));
        assert!(made.names.iter().any(|n| n == "127.0.0.1"));
        let tls = Tls::from_config(&TlsConfig::in_dir(dir.path()))
            .unwrap()
            .unwrap();
        assert!(tls.has_identity());
        tls.server().unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&made.key).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600, "the key is readable by its owner only");
        }
        let again = generate(dir.path(), &[], 30).unwrap_err();
        assert!(again.to_string().contains("ca.pem"), "{again}");
    }

    #[test]
    fn files_that_are_not_pem_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let ca = dir.path().join("ca.pem");
        std::fs::write(&ca, "not a certificate").unwrap();
        let config = TlsConfig {
            ca_file: Some(ca),
            ..TlsConfig::default()
        };
        let e = Tls::from_config(&config).unwrap_err().to_string();
        assert!(e.contains("tls.ca_file") && e.contains("ca.pem"), "{e}");
        let missing = TlsConfig::in_dir(&dir.path().join("nowhere"));
        let e = Tls::from_config(&missing).unwrap_err().to_string();
        assert!(e.contains("cannot read tls.cert_file"), "{e}");
    }

    #[test]
    fn urls_follow_the_tls_setting() {
        let e = endpoint("https://replay:50051", None).unwrap_err();
        assert!(matches!(e, TlsError::HttpsWithoutTls { .. }), "{e}");
        let plain = endpoint("http://127.0.0.1:1", None).unwrap();
        assert_eq!(plain.uri().scheme_str(), Some("http"));
        let dir = tempfile::tempdir().unwrap();
        generate(dir.path(), &[], 1).unwrap();
        let tls = Tls::from_config(&TlsConfig::in_dir(dir.path()))
            .unwrap()
            .unwrap();
        let secure = endpoint("http://127.0.0.1:1", Some(&tls)).unwrap();
        assert_eq!(secure.uri().scheme_str(), Some("https"));
    }

    #[test]
    fn a_ca_alone_is_a_client_that_cannot_serve() {
        let dir = tempfile::tempdir().unwrap();
        let made = generate(dir.path(), &[], 1).unwrap();
        let client = TlsConfig {
            ca_file: Some(made.ca),
            ..TlsConfig::default()
        };
        let tls = Tls::from_config(&client).unwrap().unwrap();
        assert!(!tls.has_identity());
        assert!(matches!(tls.server(), Err(TlsError::NoIdentity)));
    }
}
