//! Zenoh glue shared by every process node: one clap struct for session arguments (as zenoh's
//! examples share one), opening a session from `config/zenoh.json5`, publishing messages as JSON
//! with their schema in the encoding, and decoding received samples with full validation.
//!
//! The pure logic of each process never sees this crate: its node module does.

pub mod access;
pub mod certs;
pub mod clock;
pub mod event_loop;
pub mod hub;
pub mod process;
pub mod supervise;
pub mod testing;
pub mod virtual_can;

use std::path::{Path, PathBuf};

pub use event_loop::{Event, InitError, LocalSender, Node, ProcessArgs};

use hexapod_model::config::ZENOH_FILE;
use hexapod_model::messages::{self, Message, MessageError, Wire};
use thiserror::Error;
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::sample::Sample;

/// Why a session could not be opened or a message sent.
#[derive(Debug, Error)]
pub enum NodeError {
    #[error("zenoh configuration {path}: {message}")]
    Config { path: PathBuf, message: String },
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error(
        "no hub answered at {endpoints} ({detail}): is `hexapod sim` or `hexapod up` running? \
         --connect names another endpoint"
    )]
    NoHub { endpoints: String, detail: String },
}

impl NodeError {
    /// The one conversion of Zenoh's errors (boxed, without a type to match on).
    pub fn zenoh(e: impl std::fmt::Display) -> Self {
        NodeError::Zenoh(e.to_string())
    }
}

/// Zenoh session arguments shared by every process and tool: a client of the hub
/// ([`hub`]), which it reaches at the file's endpoint or `--connect`'s.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct SessionArgs {
    /// Zenoh JSON5 configuration [default: <config-dir>/zenoh.json5].
    #[arg(long, env = "ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
    /// The hub's endpoint, replacing the file's (e.g. tcp/127.0.0.1:7447). Repeatable: the
    /// first that answers is taken.
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Mutual TLS with the certificates of this directory (`hexapod certs init`): `ca.pem`,
    /// and this side's `<identity>.pem` and `.key`.
    #[arg(long, env = "HEXAPOD_CERTS", value_name = "DIR")]
    pub certs: Option<PathBuf>,
    /// The identity whose certificate to present [default: the process's own, `operator` for
    /// the tools].
    #[arg(long)]
    pub identity: Option<String>,
}

/// Zenoh's TLS settings (`transport/link/tls`) for `identity` of the certificate directory
/// `dir`: its certificate and key presented, the robot's authority required of the other
/// side (mutual TLS).
pub fn tls_settings(dir: &Path, identity: &str) -> serde_json::Value {
    let file = |name: String| dir.join(name).display().to_string();
    let (cert, key) = (
        file(format!("{identity}.pem")),
        file(format!("{identity}.key")),
    );
    serde_json::json!({
        "root_ca_certificate": file("ca.pem".into()),
        "enable_mtls": true,
        "listen_certificate": cert,
        "listen_private_key": key,
        "connect_certificate": cert,
        "connect_private_key": key,
    })
}

/// Mutual TLS for `identity` into a Zenoh configuration, its files checked first (Zenoh's own
/// error for a missing file names none).
pub(crate) fn set_tls(
    config: &mut zenoh::Config,
    dir: &Path,
    identity: &str,
) -> Result<(), String> {
    let settings = tls_settings(dir, identity);
    for key in [
        "root_ca_certificate",
        "listen_certificate",
        "listen_private_key",
    ] {
        let path = settings[key].as_str().unwrap_or_default();
        if let Err(e) = std::fs::metadata(path) {
            return Err(format!(
                "--certs: {path}: {e} (made by `hexapod certs init`)"
            ));
        }
    }
    config
        .insert_json5("transport/link/tls", &settings.to_string())
        .map_err(|e| format!("--certs: {e}"))
}

pub(crate) fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|e| format!("{e:?}")).collect();
    format!("[{}]", quoted.join(","))
}

impl SessionArgs {
    /// The Zenoh configuration: the file, then the endpoint overrides; mutual TLS as
    /// `--identity` or else `operator` (the tools) when `--certs` is given.
    pub fn zenoh_config(&self, config_dir: &Path) -> Result<zenoh::Config, NodeError> {
        self.zenoh_config_as(config_dir, "operator")
    }

    /// As [`Self::zenoh_config`], presenting `identity`'s certificate unless `--identity`
    /// names another.
    pub fn zenoh_config_as(
        &self,
        config_dir: &Path,
        identity: &str,
    ) -> Result<zenoh::Config, NodeError> {
        let path = self
            .zenoh_config
            .clone()
            .unwrap_or_else(|| config_dir.join(ZENOH_FILE));
        let config_error = |message: String| NodeError::Config {
            path: path.clone(),
            message,
        };
        let mut config =
            zenoh::Config::from_file(&path).map_err(|e| config_error(e.to_string()))?;
        if !self.connect.is_empty() {
            config
                .insert_json5("connect/endpoints", &json_list(&self.connect))
                .map_err(|e| config_error(format!("--connect: {e}")))?;
        }
        set_metadata(&mut config).map_err(config_error)?;
        if let Some(dir) = &self.certs {
            let identity = self.identity.as_deref().unwrap_or(identity);
            set_tls(&mut config, dir, identity).map_err(config_error)?;
        }
        Ok(config)
    }

    /// A client of the hub at `endpoint`.
    pub fn connecting_to(endpoint: &str) -> Self {
        Self {
            connect: vec![endpoint.to_string()],
            ..Self::default()
        }
    }

    /// Open a session with this configuration (a tool's: identity `operator` under TLS).
    pub async fn open(&self, config_dir: &Path) -> Result<zenoh::Session, NodeError> {
        self.open_as(config_dir, "operator").await
    }

    /// Open a session as `identity` (under TLS, unless `--identity` names another).
    pub async fn open_as(
        &self,
        config_dir: &Path,
        identity: &str,
    ) -> Result<zenoh::Session, NodeError> {
        let config = self.zenoh_config_as(config_dir, identity)?;
        let endpoints = config.get_json("connect/endpoints").unwrap_or_default();
        zenoh::open(config).await.map_err(|e| {
            let detail = e.to_string();
            if detail.contains("Unable to connect") {
                NodeError::NoHub {
                    endpoints,
                    detail: "timed out".into(),
                }
            } else {
                NodeError::zenoh(detail)
            }
        })
    }
}

/// What a session says of itself in its admin space (Zenoh's `metadata`), for
/// `hexapod monitor --links`: which program, which process, on which host, since when.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SessionMetadata {
    /// The program, with its subcommand (`hexapod-planner`, `hexapod monitor`).
    pub name: String,
    pub pid: u32,
    pub host: String,
    pub started_unix_ms: u64,
}

impl SessionMetadata {
    /// This process's.
    pub fn of_this_process() -> Self {
        let mut args = std::env::args();
        let program = args
            .next()
            .map(|a| a.rsplit('/').next().unwrap_or_default().to_string())
            .unwrap_or_default();
        let name = match args.next() {
            Some(sub) if !sub.starts_with('-') => format!("{program} {sub}"),
            _ => program,
        };
        Self {
            name,
            pid: std::process::id(),
            host: std::fs::read_to_string("/proc/sys/kernel/hostname")
                .map(|h| h.trim().to_string())
                .unwrap_or_default(),
            started_unix_ms: clock::wall_now_ns() / 1_000_000,
        }
    }
}

/// This process's [`SessionMetadata`] into a Zenoh configuration.
pub(crate) fn set_metadata(config: &mut zenoh::Config) -> Result<(), String> {
    let metadata =
        serde_json::to_string(&SessionMetadata::of_this_process()).map_err(|e| e.to_string())?;
    config
        .insert_json5("metadata", &metadata)
        .map_err(|e| format!("metadata: {e}"))
}

/// The Zenoh encoding of a message type: its wire form's MIME type with the type's schema name
/// (`application/json;hexapod.RobotState`, `application/protobuf;foxglove.Grid`).
pub fn encoding_of<T: Message>() -> Encoding {
    let mime = match T::WIRE {
        Wire::Json => Encoding::APPLICATION_JSON,
        Wire::Protobuf => Encoding::APPLICATION_PROTOBUF,
    };
    mime.with_schema(T::SCHEMA)
}

/// The envelope's `seq` as an attachment, for a wire form without a field for it: eight bytes,
/// little-endian.
fn seq_attachment(seq: u64) -> ZBytes {
    ZBytes::from(seq.to_le_bytes().to_vec())
}

/// The envelope's `seq` a sample carries beside its payload, if it carries one.
pub fn seq_of(sample: &Sample) -> Option<u64> {
    let bytes = sample.attachment()?.to_bytes();
    Some(u64::from_le_bytes(bytes.as_ref().try_into().ok()?))
}

/// When a sample was put, by its publisher's clock (its Zenoh timestamp, which every session
/// of the stack adds), nanoseconds since the Unix epoch.
pub fn put_wall_ns(sample: &Sample) -> Option<u64> {
    sample
        .timestamp()
        .map(|t| t.get_time().to_duration().as_nanos() as u64)
}

/// A publisher of one message type on one key.
pub struct MessagePublisher<T: Message> {
    publisher: zenoh::pubsub::Publisher<'static>,
    _type: std::marker::PhantomData<T>,
}

impl<T: Message> MessagePublisher<T> {
    pub async fn declare(session: &zenoh::Session, key: String) -> Result<Self, NodeError> {
        let publisher = session
            .declare_publisher(key)
            .encoding(encoding_of::<T>())
            .await
            .map_err(NodeError::zenoh)?;
        Ok(Self {
            publisher,
            _type: std::marker::PhantomData,
        })
    }

    pub async fn put(&self, message: &T) -> Result<(), NodeError> {
        let put = self.publisher.put(messages::encode(message));
        match message.seq_beside_payload() {
            Some(seq) => put.attachment(seq_attachment(seq)).await,
            None => put.await,
        }
        .map_err(NodeError::zenoh)
    }

    pub fn key(&self) -> &str {
        self.publisher.key_expr().as_str()
    }
}

/// The schema name a sample declares in its encoding (`application/json;<schema>`), if any.
pub fn schema_of(sample: &Sample) -> Option<String> {
    let encoding = sample.encoding().to_string();
    let (_, schema) = encoding.split_once(';')?;
    Some(schema.to_owned())
}

/// Decode and validate a received sample as `T`: the encoding must be `T`'s wire form naming
/// `T`'s schema.
pub fn decode_sample<T: Message>(sample: &Sample) -> Result<T, MessageError> {
    let encoding = sample.encoding().to_string();
    if encoding != messages::encoding::<T>() {
        return Err(MessageError::UnknownSchema {
            expected: T::SCHEMA,
            got: encoding,
        });
    }
    messages::decode_with_seq(
        &sample.payload().to_bytes(),
        Some(T::SCHEMA),
        seq_of(sample),
    )
}

/// Why a received sample was not used: it did not decode as its type, or the process's core
/// refused what it said.
#[derive(Debug, Error)]
pub enum SampleRefused<E: std::error::Error + 'static> {
    #[error(transparent)]
    Decode(MessageError),
    #[error(transparent)]
    Refused(E),
}

/// Decode and validate `sample` as `T`, and hand it to the core's `take`.
pub fn with_sample<T: Message, R, E: std::error::Error + 'static>(
    sample: &Sample,
    take: impl FnOnce(T) -> Result<R, E>,
) -> Result<R, SampleRefused<E>> {
    take(decode_sample(sample).map_err(SampleRefused::Decode)?).map_err(SampleRefused::Refused)
}

/// Declare this process's liveliness token `hexapod/<robot_id>/alive/<process>`; it lives as long
/// as the returned token (or the session).
pub async fn declare_alive(
    session: &zenoh::Session,
    keys: &hexapod_model::keys::Keys,
    process: hexapod_model::keys::Process,
) -> Result<zenoh::liveliness::LivelinessToken, NodeError> {
    session
        .liveliness()
        .declare_token(keys.alive(process))
        .await
        .map_err(NodeError::zenoh)
}
