//! The robot's hub: a Zenoh router (zenoh's own, in router mode) that every process of the stack
//! and every tool reaches as a client, at endpoints everyone knows (`config/hub.json5`,
//! `tcp/127.0.0.1:7447` by default). Clients never link to each other, so every sample passes
//! the hub, where access control applies.

use std::net::{SocketAddr, TcpListener, ToSocketAddrs};
use std::path::{Path, PathBuf};

use hexapod_model::config::HUB_FILE;
use thiserror::Error;

use crate::{json_list, set_metadata, set_tls, NodeError, SessionMetadata};

/// The option that replaces the hub's endpoints, named in errors.
pub const LISTEN_OPTION: &str = "--hub-listen";

/// Why the hub could not start.
#[derive(Debug, Error)]
pub enum HubError {
    #[error("hub configuration {path}: {message}")]
    Config { path: PathBuf, message: String },
    #[error(
        "the hub's endpoint {endpoint} is taken: port {port} is in use (another hexapod sim or \
         up?); choose another with {LISTEN_OPTION} {proto}/ADDRESS:PORT"
    )]
    PortTaken {
        endpoint: String,
        proto: String,
        port: u16,
    },
    #[error("the hub's endpoint {endpoint}: {message}")]
    Endpoint { endpoint: String, message: String },
    #[error(transparent)]
    Node(#[from] NodeError),
}

/// The hub's command-line arguments.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct HubArgs {
    /// The hub's Zenoh JSON5 configuration [default: <config-dir>/hub.json5].
    #[arg(long)]
    pub hub_config: Option<PathBuf>,
    /// Endpoints the hub listens on, replacing the file's (e.g. tcp/127.0.0.1:7447; port 0
    /// takes a free one). Repeatable.
    #[arg(long = "hub-listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Mutual TLS with the certificates of this directory (`hexapod certs init`): the hub
    /// presents `hub.pem` and takes only clients the robot's authority vouches for.
    #[arg(long = "hub-certs", value_name = "DIR")]
    pub certs: Option<PathBuf>,
    /// The robot whose keys the access control (with `certs`) grants.
    #[arg(skip)]
    pub robot_id: Option<String>,
}

/// A running hub: its session (a full one: the launcher subscribes and records on it) and the
/// endpoints it listens on, with every port resolved.
pub struct Hub {
    pub session: zenoh::Session,
    pub endpoints: Vec<String>,
}

impl Hub {
    /// The endpoint to give the processes that connect to it: the first.
    pub fn endpoint(&self) -> &str {
        &self.endpoints[0]
    }
}

/// An endpoint's protocol, address and port, and what follows the address (`?...`, `#...`).
#[derive(Debug, Clone, PartialEq)]
struct Endpoint {
    proto: String,
    host: String,
    port: u16,
    tail: String,
}

impl Endpoint {
    fn parse(text: &str) -> Result<Self, String> {
        let (proto, rest) = text
            .split_once('/')
            .ok_or_else(|| "not PROTOCOL/ADDRESS:PORT".to_string())?;
        let end = rest.find(['?', '#']).unwrap_or(rest.len());
        let (address, tail) = rest.split_at(end);
        let (host, port) = address
            .rsplit_once(':')
            .ok_or_else(|| format!("`{address}` has no port"))?;
        let port = port
            .parse()
            .map_err(|_| format!("`{port}` is not a port number"))?;
        Ok(Self {
            proto: proto.to_string(),
            host: host.to_string(),
            port,
            tail: tail.to_string(),
        })
    }

    /// Whether the link runs over TCP (whose port can be checked and chosen here).
    fn is_tcp(&self) -> bool {
        matches!(self.proto.as_str(), "tcp" | "tls")
    }

    fn socket_address(&self) -> Result<SocketAddr, String> {
        let host = self.host.trim_start_matches('[').trim_end_matches(']');
        (host, self.port)
            .to_socket_addrs()
            .map_err(|e| format!("`{host}`: {e}"))?
            .next()
            .ok_or_else(|| format!("`{host}` has no address"))
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}:{}{}", self.proto, self.host, self.port, self.tail)
    }
}

/// The listen endpoints of a configuration: a list, or a list per mode (the router's taken).
fn listen_endpoints(config: &zenoh::Config) -> Result<Vec<String>, String> {
    let json = config
        .get_json("listen/endpoints")
        .map_err(|e| e.to_string())?;
    let value: serde_json::Value = serde_json::from_str(&json).map_err(|e| e.to_string())?;
    let list = value.get("router").unwrap_or(&value);
    serde_json::from_value(list.clone()).map_err(|e| format!("listen/endpoints: {e}"))
}

/// A TCP endpoint with port 0 given a free port, and any TCP endpoint checked to be free, so
/// that a taken port gets an error naming it (and the endpoint handed to the processes is the
/// one listened on).
fn resolve(text: &str) -> Result<String, HubError> {
    let endpoint_error = |message: String| HubError::Endpoint {
        endpoint: text.to_string(),
        message,
    };
    let mut endpoint = Endpoint::parse(text).map_err(endpoint_error)?;
    if !endpoint.is_tcp() {
        return Ok(text.to_string());
    }
    let address = endpoint.socket_address().map_err(endpoint_error)?;
    match TcpListener::bind(address) {
        Ok(listener) => {
            endpoint.port = listener
                .local_addr()
                .map_err(|e| endpoint_error(e.to_string()))?
                .port();
            Ok(endpoint.to_string())
        }
        Err(e) if e.kind() == std::io::ErrorKind::AddrInUse => Err(HubError::PortTaken {
            endpoint: text.to_string(),
            proto: endpoint.proto,
            port: endpoint.port,
        }),
        Err(e) => Err(endpoint_error(e.to_string())),
    }
}

impl HubArgs {
    /// A hub on a free port of 127.0.0.1 (IPv4: User-Mode Linux has no IPv6), for tests and
    /// stacks that run side by side.
    pub fn loopback() -> Self {
        Self {
            listen: vec!["tcp/127.0.0.1:0".into()],
            ..Self::default()
        }
    }

    fn path(&self, config_dir: &Path) -> PathBuf {
        self.hub_config
            .clone()
            .unwrap_or_else(|| config_dir.join(HUB_FILE))
    }

    /// The hub's configuration: the file, in router mode, with its endpoints resolved (and
    /// replaced by `--hub-listen`'s); the endpoints.
    pub fn zenoh_config(
        &self,
        config_dir: &Path,
    ) -> Result<(zenoh::Config, Vec<String>), HubError> {
        let path = self.path(config_dir);
        let config_error = |message: String| HubError::Config {
            path: path.clone(),
            message,
        };
        let mut config =
            zenoh::Config::from_file(&path).map_err(|e| config_error(e.to_string()))?;
        config
            .insert_json5("mode", "\"router\"")
            .map_err(|e| config_error(e.to_string()))?;
        let given = if self.listen.is_empty() {
            listen_endpoints(&config).map_err(config_error)?
        } else {
            self.listen.clone()
        };
        if given.is_empty() {
            return Err(config_error(format!(
                "no endpoint to listen on: give one in listen/endpoints or {LISTEN_OPTION}"
            )));
        }
        let endpoints = given
            .iter()
            .map(|e| resolve(e))
            .collect::<Result<Vec<_>, _>>()?;
        config
            .insert_json5("listen/endpoints", &json_list(&endpoints))
            .map_err(|e| config_error(format!("{LISTEN_OPTION}: {e}")))?;
        set_metadata(&mut config).map_err(config_error)?;
        if let Some(dir) = &self.certs {
            set_tls(&mut config, dir, crate::certs::HUB).map_err(config_error)?;
            // Certificates name who connects; access control says what each may do.
            let robot_id = self.robot_id.as_deref().ok_or_else(|| {
                config_error("mutual TLS without a robot id for the access control".into())
            })?;
            let keys = hexapod_model::keys::Keys::new(robot_id)
                .map_err(|e| config_error(e.to_string()))?;
            config
                .insert_json5(
                    "access_control",
                    &crate::access::access_control(&keys).to_string(),
                )
                .map_err(|e| config_error(format!("access_control: {e}")))?;
        }
        Ok((config, endpoints))
    }

    /// Start the hub.
    pub async fn open(&self, config_dir: &Path) -> Result<Hub, HubError> {
        let (config, endpoints) = self.zenoh_config(config_dir)?;
        let session = zenoh::open(config).await.map_err(NodeError::zenoh)?;
        Ok(Hub { session, endpoints })
    }
}

/// A router's view of itself, from its admin space (`@/<zid>/router`).
#[derive(Debug, Clone, serde::Deserialize)]
pub struct RouterInfo {
    pub zid: String,
    /// Zenoh's `metadata`: ours ([`SessionMetadata`]) or whatever another program set.
    #[serde(default)]
    pub metadata: serde_json::Value,
    #[serde(default)]
    pub locators: Vec<String>,
    #[serde(default)]
    pub sessions: Vec<RouterSession>,
}

/// One session a router has: the other side's id and kind, and its links.
#[derive(Debug, Clone, serde::Deserialize)]
pub struct RouterSession {
    pub peer: String,
    pub whatami: String,
    #[serde(default)]
    pub links: Vec<RouterLink>,
}

/// A link of a session: its local and remote locators (`tcp/127.0.0.1:7447`).
#[derive(Debug, Clone, serde::Deserialize)]
pub struct RouterLink {
    pub src: String,
    pub dst: String,
}

/// A client's view of itself, from its admin space (`@/<zid>/client`).
#[derive(Debug, Clone, serde::Deserialize)]
pub struct ClientInfo {
    pub zid: String,
    /// Zenoh's `metadata`: ours ([`SessionMetadata`]) or whatever another program set.
    #[serde(default)]
    pub metadata: serde_json::Value,
}

/// Ours, if that is what `metadata` holds.
pub fn metadata_of(metadata: &serde_json::Value) -> Option<SessionMetadata> {
    serde_json::from_value(metadata.clone()).ok()
}

/// Every router reachable from `session`, as its admin space describes it (routers whose admin
/// space is off or not readable do not answer).
pub async fn routers(session: &zenoh::Session) -> Result<Vec<RouterInfo>, NodeError> {
    admin(session, "@/*/router").await
}

/// Every client reachable from `session` whose admin space answers.
pub async fn clients(session: &zenoh::Session) -> Result<Vec<ClientInfo>, NodeError> {
    admin(session, "@/*/client").await
}

async fn admin<T: serde::de::DeserializeOwned>(
    session: &zenoh::Session,
    key: &str,
) -> Result<Vec<T>, NodeError> {
    let replies = session
        .get(key)
        .timeout(std::time::Duration::from_secs(2))
        .await
        .map_err(NodeError::zenoh)?;
    let mut infos = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.into_result() else {
            continue;
        };
        match serde_json::from_slice::<T>(&sample.payload().to_bytes()) {
            Ok(info) => infos.push(info),
            Err(e) => tracing::warn!(key = %sample.key_expr(), "admin space reply: {e}"),
        }
    }
    Ok(infos)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_parse_with_their_tails_and_print_back() {
        let e = Endpoint::parse("tls/10.0.0.1:7447#iface=eth0").unwrap();
        assert_eq!(
            (e.proto.as_str(), e.host.as_str(), e.port, e.tail.as_str()),
            ("tls", "10.0.0.1", 7447, "#iface=eth0")
        );
        assert_eq!(e.to_string(), "tls/10.0.0.1:7447#iface=eth0");
        let v6 = Endpoint::parse("tcp/[::1]:0").unwrap();
        assert_eq!((v6.host.as_str(), v6.port), ("[::1]", 0));
        assert!(Endpoint::parse("tcp/127.0.0.1").is_err());
        assert!(Endpoint::parse("127.0.0.1:7447").is_err());
        assert!(Endpoint::parse("tcp/127.0.0.1:http").is_err());
    }

    #[test]
    fn port_zero_gets_a_free_port_and_a_taken_port_is_named_with_the_option() {
        let resolved = resolve("tcp/127.0.0.1:0").unwrap();
        let port = Endpoint::parse(&resolved).unwrap().port;
        assert_ne!(port, 0, "{resolved}");
        let taken = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = taken.local_addr().unwrap().port();
        let e = resolve(&format!("tcp/127.0.0.1:{port}")).unwrap_err();
        let text = e.to_string();
        assert!(matches!(e, HubError::PortTaken { .. }), "{text}");
        assert!(text.contains(&format!("port {port}")), "{text}");
        assert!(text.contains(LISTEN_OPTION), "{text}");
        // Not TCP: left to Zenoh.
        assert_eq!(resolve("udp/127.0.0.1:0").unwrap(), "udp/127.0.0.1:0");
    }

    #[test]
    fn the_shipped_hub_is_a_router_on_the_well_known_endpoint() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let path = dir.join(HUB_FILE);
        let config = zenoh::Config::from_file(&path).unwrap();
        assert_eq!(
            listen_endpoints(&config).unwrap(),
            ["tcp/127.0.0.1:7447"],
            "{}",
            path.display()
        );
        let (config, endpoints) = HubArgs::loopback().zenoh_config(&dir).unwrap();
        assert_eq!(config.get_json("mode").unwrap(), "\"router\"");
        assert_eq!(listen_endpoints(&config).unwrap(), endpoints);
        assert!(endpoints[0].starts_with("tcp/127.0.0.1:"));
    }
}
