//! `hexapod view`: a robot's stack live in Foxglove. The `foxglove` crate's own WebSocket server
//! (Foxglove's live protocol, `foxglove.sdk.v1`) serves, under the keys they travel on,
//! the bulk data as it already is (Foxglove's protobuf: the depth image and its calibration,
//! the cloud, the elevation and cost maps), and the views [`hexapod_recording::views`] makes of the
//! other messages (the transforms, the robot, its support polygon and margin, the plan, the
//! footholds and the terrain profiles). In Foxglove: Open connection, `ws://HOST:PORT`.
//!
//! [`LiveView`] is the core (a sample in, what to log on which channel out); [`view`] moves
//! the bytes between Zenoh and the server.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use anyhow::{bail, Context as _, Result};
use clap::Args;
use foxglove::{Context, PartialMetadata, RawChannel, Schema};
use hexapod_model::config::ConfigSet;
use hexapod_model::keys::{Keys, Topic};
use hexapod_model::messages::{
    self, CameraCalibration, CostMap, DepthImage, ElevationMap, Message, PointCloud,
};
use hexapod_node::clock::wall_now_ns;
use hexapod_node::SessionArgs;
use thiserror::Error;
use tokio::sync::mpsc;

use hexapod_recording::views::{View, ViewMessage, Views, VIEW_TOPICS};

#[derive(Debug, Args)]
pub struct ViewArgs {
    /// The WebSocket server's address, HOST:PORT (port 0: any free port, printed).
    #[arg(long, default_value = "127.0.0.1:8765")]
    pub listen: String,
    /// The robot to view [default: robot.toml's id].
    #[arg(long)]
    pub robot_id: Option<String>,
    /// Stop after this many seconds [default: until SIGINT or SIGTERM].
    #[arg(long)]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub session: SessionArgs,
}

/// The bulk topics, forwarded as they travel.
const BULK_TOPICS: [Topic; 5] = [
    Topic::DepthImage,
    Topic::DepthCalibration,
    Topic::DepthPoints,
    Topic::ElevationMap,
    Topic::CostMap,
];

/// What to log for one sample.
#[derive(Debug, Clone, PartialEq)]
pub enum Logged {
    /// The sample's own bytes on the channel named by its key, in the Foxglove schema named.
    Forward { topic: String, schema: &'static str },
    /// A view of it.
    View(View),
}

/// Why a sample was not shown.
#[derive(Debug, Error, PartialEq)]
pub enum Refused {
    #[error("{key}: encoding {encoding:?} is not {expected:?}")]
    Encoding {
        key: String,
        encoding: String,
        expected: String,
    },
    #[error("{key}: {reason}")]
    Invalid { key: String, reason: String },
}

/// The live view's core: which samples of one robot go to which channel, validated.
#[derive(Debug)]
pub struct LiveView {
    keys: Keys,
    views: Views,
    /// Samples refused, by key.
    pub refused: HashMap<String, u64>,
}

impl LiveView {
    pub fn new(keys: Keys, views: Views) -> Self {
        Self {
            keys,
            views,
            refused: HashMap::new(),
        }
    }

    /// The channels to advertise from the start: each bulk key and each view, with its schema
    /// name.
    pub fn channels(&self) -> Vec<(String, &'static str)> {
        BULK_TOPICS
            .iter()
            .map(|&t| (self.keys.topic(t), bulk_schema(t)))
            .chain(VIEW_TOPICS.iter().map(|&(t, s)| (t.to_owned(), s)))
            .collect()
    }

    /// What to log for a sample of `key` with its Zenoh `encoding`: a bulk sample itself when
    /// it decodes and validates as its type, the views of any other.
    pub fn sample(
        &mut self,
        key: &str,
        encoding: &str,
        payload: &[u8],
    ) -> Result<Vec<Logged>, Refused> {
        let result = self.route(key, encoding, payload);
        if result.is_err() {
            *self.refused.entry(key.to_owned()).or_insert(0) += 1;
        }
        result
    }

    fn route(&mut self, key: &str, encoding: &str, payload: &[u8]) -> Result<Vec<Logged>, Refused> {
        let Some(topic) = self.keys.topic_of(key) else {
            return Ok(Vec::new());
        };
        if !BULK_TOPICS.contains(&topic) {
            return Ok(self
                .views
                .of(encoding, payload)
                .into_iter()
                .map(Logged::View)
                .collect());
        }
        let schema = bulk_schema(topic);
        let expected = format!("application/protobuf;{schema}");
        if encoding != expected {
            return Err(Refused::Encoding {
                key: key.into(),
                encoding: encoding.into(),
                expected,
            });
        }
        fn valid<M: Message>(payload: &[u8]) -> Result<(), String> {
            messages::decode::<M>(payload, Some(M::SCHEMA))
                .map(|_| ())
                .map_err(|e| e.to_string())
        }
        match topic {
            Topic::DepthImage => valid::<DepthImage>(payload),
            Topic::DepthCalibration => valid::<CameraCalibration>(payload),
            Topic::DepthPoints => valid::<PointCloud>(payload),
            Topic::ElevationMap => valid::<ElevationMap>(payload),
            _ => valid::<CostMap>(payload),
        }
        .map_err(|reason| Refused::Invalid {
            key: key.into(),
            reason,
        })?;
        Ok(vec![Logged::Forward {
            topic: key.into(),
            schema,
        }])
    }
}

fn bulk_schema(topic: Topic) -> &'static str {
    match topic {
        Topic::DepthImage => DepthImage::SCHEMA,
        Topic::DepthCalibration => CameraCalibration::SCHEMA,
        Topic::DepthPoints => PointCloud::SCHEMA,
        Topic::ElevationMap => ElevationMap::SCHEMA,
        _ => CostMap::SCHEMA,
    }
}

/// The Foxglove schema (protobuf, its `FileDescriptorSet`) of a schema name the stack uses.
fn foxglove_schema(name: &str) -> Option<Schema> {
    use foxglove::Encode;
    match name {
        "foxglove.FrameTransform" => foxglove::messages::FrameTransform::get_schema(),
        "foxglove.SceneUpdate" => foxglove::messages::SceneUpdate::get_schema(),
        _ => messages::recording_schema_named(name)
            .map(|(_, encoding, data)| Schema::new(name, encoding, data.into_owned())),
    }
}

/// HOST:PORT.
fn host_port(listen: &str) -> Result<(String, u16)> {
    let (host, port) = listen
        .rsplit_once(':')
        .with_context(|| format!("--listen {listen:?}: give HOST:PORT"))?;
    let port = port
        .parse()
        .with_context(|| format!("--listen {listen:?}: {port:?} is not a port"))?;
    Ok((host.trim_matches(['[', ']']).to_owned(), port))
}

/// `hexapod view`.
pub fn view(config_dir: &Path, args: &ViewArgs) -> Result<()> {
    if let Some(d) = args.duration {
        if !(d.is_finite() && d > 0.0) {
            bail!("--duration must be a positive number of seconds, not {d}");
        }
    }
    let (host, port) = host_port(&args.listen)?;
    let set = ConfigSet::load(config_dir).map_err(anyhow::Error::new)?;
    let keys = Keys::new(args.robot_id.as_deref().unwrap_or(&set.robot.id))?;
    let mut core = LiveView::new(keys.clone(), Views::from_set(&set)?);
    crate::runtime()?.block_on(async {
        let session = args.session.open(config_dir).await?;
        let context = Context::new();
        let server = context
            .websocket_server()
            .name(format!("hexapod {}", keys.robot_id()))
            .bind(host.clone(), port)
            .tokio_runtime(&tokio::runtime::Handle::current())
            .start()
            .await
            .with_context(|| format!("starting Foxglove's WebSocket server on {host}:{port}"))?;
        let mut channels: HashMap<String, Arc<RawChannel>> = HashMap::new();
        for (topic, schema) in core.channels() {
            let channel = context
                .channel_builder(topic.as_str())
                .schema(foxglove_schema(schema))
                .message_encoding(ViewMessage::message_encoding())
                .build_raw()
                .with_context(|| format!("the channel {topic}"))?;
            channels.insert(topic, channel);
        }
        eprintln!(
            "view: {} live on ws://{host}:{} (Foxglove: Open connection), {} channels",
            keys.robot_id(),
            server.port(),
            channels.len()
        );
        let (tx, mut rx) = mpsc::channel::<(String, String, Vec<u8>, u64)>(256);
        let _subscriber = session
            .declare_subscriber(keys.all())
            .callback(move |sample| {
                // A full queue drops the sample, as a slow viewer must not hold the stack up.
                let _ = tx.try_send((
                    sample.key_expr().to_string(),
                    sample.encoding().to_string(),
                    sample.payload().to_bytes().into_owned(),
                    wall_now_ns(),
                ));
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {}: {e}", keys.all()))?;
        let stop = crate::live::until_stopped(args.duration);
        tokio::pin!(stop);
        loop {
            tokio::select! {
                received = rx.recv() => {
                    let Some((key, encoding, payload, received_ns)) = received else { break };
                    let logged = match core.sample(&key, &encoding, &payload) {
                        Ok(logged) => logged,
                        Err(refused) => {
                            tracing::warn!("view: refused {refused} ({} from this key)", core.refused[&key]);
                            continue;
                        }
                    };
                    let meta = PartialMetadata { log_time: Some(received_ns) };
                    for item in logged {
                        match item {
                            Logged::Forward { topic, .. } => {
                                if let Some(channel) = channels.get(&topic) {
                                    channel.log_with_meta(&payload, meta);
                                }
                            }
                            Logged::View(view) => {
                                if let Some(channel) = channels.get(view.topic) {
                                    channel.log_with_meta(&view.message.encode(), meta);
                                }
                            }
                        }
                    }
                }
                _ = &mut stop => break,
            }
        }
        let refused: u64 = core.refused.values().sum();
        eprintln!("view: stopped; {refused} samples refused");
        server.stop().wait().await;
        session.close().await.map_err(anyhow::Error::msg)?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use hexapod_recording::testing;

    fn core() -> LiveView {
        LiveView::new(Keys::new("r1").unwrap(), Views::new(None, Some(0.125)))
    }

    #[test]
    fn every_channel_has_a_foxglove_schema() {
        let channels = core().channels();
        assert_eq!(channels.len(), BULK_TOPICS.len() + VIEW_TOPICS.len());
        for (topic, name) in channels {
            let schema = foxglove_schema(name).unwrap_or_else(|| panic!("{topic}: {name}"));
            assert_eq!(schema.encoding, "protobuf", "{topic}");
            assert!(!schema.data.is_empty(), "{topic}");
        }
    }

    #[test]
    fn a_bulk_sample_is_forwarded_only_as_its_type() {
        let mut view = core();
        let (encoding, payload) = testing::elevation_map_sample();
        let key = "hexapod/r1/perception/elevation_map";
        assert_eq!(
            view.sample(key, &encoding, &payload).unwrap(),
            [Logged::Forward {
                topic: key.into(),
                schema: "foxglove.Grid"
            }]
        );
        // The same bytes under another schema, and bytes that are not a map, are refused and
        // counted.
        let err = view
            .sample(key, "application/protobuf;foxglove.PointCloud", &payload)
            .unwrap_err();
        assert!(matches!(err, Refused::Encoding { .. }), "{err}");
        let err = view.sample(key, &encoding, &payload[..payload.len() / 2]);
        assert!(matches!(err, Err(Refused::Invalid { .. })), "{err:?}");
        assert_eq!(view.refused[key], 2);
        // Another robot's keys are not this view's.
        let other = "hexapod/r2/perception/elevation_map";
        assert_eq!(view.sample(other, &encoding, &payload), Ok(vec![]));
    }

    #[test]
    fn a_state_gives_its_transform_and_support() {
        let mut view = core();
        let (encoding, payload) = testing::robot_state_sample();
        let logged = view
            .sample("hexapod/r1/servo/state", &encoding, &payload)
            .unwrap();
        let topics: Vec<&str> = logged
            .iter()
            .map(|l| match l {
                Logged::View(v) => v.topic,
                Logged::Forward { .. } => panic!("a state is not forwarded"),
            })
            .collect();
        // Without a model, no robot drawn.
        assert_eq!(topics, ["/tf", "/scene/support"]);
    }

    #[test]
    fn listen_is_host_and_port() {
        assert_eq!(
            host_port("127.0.0.1:8765").unwrap(),
            ("127.0.0.1".into(), 8765)
        );
        assert_eq!(host_port("[::1]:0").unwrap(), ("::1".into(), 0));
        assert!(host_port("localhost").is_err());
        assert!(host_port("h:port").is_err());
    }
}
