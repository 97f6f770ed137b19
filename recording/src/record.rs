//! Recording Zenoh samples into MCAP (`hexapod record`, `hexapod sim --record`) and playing
//! recordings back (`hexapod replay`).
//!
//! Every sample goes into a channel named by its key expression, with its type's schema: the
//! JSON messages their JSON Schema (schema encoding `jsonschema`, message encoding `json`), the
//! bulk messages their Foxglove protobuf schema (`foxglove.PointCloud`, `foxglove.Grid`: schema
//! and message encoding `protobuf`, the schema's `FileDescriptorSet` from the `foxglove` crate),
//! so Foxglove decodes and draws them natively. Each channel's metadata keeps the sample's Zenoh
//! encoding, which replay publishes again. The Foxglove views of [`crate::views`] are added
//! beside them (`/tf` and the `/scene/...` topics, protobuf in Foxglove's schemas).
//!
//! A recording keeps at most record.toml's rate of the topics it limits ([`RateLimits`]: the
//! camera's images and the maps, sent at 10 Hz, are kept at 2 Hz by default), every message of
//! the others.
//!
//! Recordings made before the bulk messages were protobuf hold them as JSON
//! (`application/json;hexapod.ElevationMap`): [`read_samples`] reads them as today's protobuf.
//!
//! Chunks are cut at least every [`CHUNK_PERIOD_S`] (of the wall clock, whether samples come or
//! not), and each cut is flushed to the disk (`fdatasync`), so a killed recorder or a power cut
//! loses at most the last second: [`recover`] rewrites what a file holds up to its torn end as a
//! whole MCAP file with its summary.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use hexapod_model::config::RecordConfig;
use hexapod_model::keys::{parse_topic, Topic};
use hexapod_model::messages;

use crate::mcap_read::Messages;
use crate::views::{View, ViewMessage, Views};
use crate::RecordingError;

type Result<T, E = RecordingError> = std::result::Result<T, E>;

/// The longest a chunk stays open, seconds of log time.
pub const CHUNK_PERIOD_S: f64 = 1.0;
/// Channel metadata key holding the Zenoh encoding of the samples.
pub const ENCODING_KEY: &str = "zenoh_encoding";
/// Channel metadata key holding the stack's own schema name.
pub const SCHEMA_KEY: &str = "hexapod_schema";

/// Counts of what a recording holds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecordStats {
    pub messages: u64,
    pub bytes: u64,
    pub channels: u64,
    /// Messages left out by the rate limits.
    pub left_out: u64,
}

/// Which messages of each topic a recording keeps: at most record.toml's `max_rate_hz` of the
/// topics it names (the first message due in each period), every message of the others.
#[derive(Debug, Clone, Default)]
pub struct RateLimits {
    periods_ns: HashMap<Topic, u64>,
    /// Per key, when its next message is due.
    due_ns: HashMap<String, u64>,
}

impl RateLimits {
    pub fn from_config(config: &RecordConfig) -> Self {
        let periods_ns = Topic::ALL
            .into_iter()
            .filter_map(|t| Some((t, (1e9 / config.max_rate_hz(t)?).round() as u64)))
            .collect();
        Self {
            periods_ns,
            due_ns: HashMap::new(),
        }
    }

    /// Whether the message of `key` at `log_time_ns` is kept. The due times keep to their
    /// period (a message a little early for one is kept at the next), so that a topic sent
    /// faster than its limit is kept at its limit on average.
    pub fn keep(&mut self, key: &str, log_time_ns: u64) -> bool {
        let Some(&period_ns) = parse_topic(key).and_then(|(_, t)| self.periods_ns.get(&t)) else {
            return true;
        };
        match self.due_ns.get_mut(key) {
            Some(due_ns) if log_time_ns < *due_ns => false,
            Some(due_ns) => {
                let late_ns = log_time_ns - *due_ns;
                *due_ns = match late_ns < period_ns {
                    true => *due_ns + period_ns,
                    false => log_time_ns + period_ns,
                };
                true
            }
            None => {
                self.due_ns.insert(key.to_owned(), log_time_ns + period_ns);
                true
            }
        }
    }
}

/// An MCAP file being written.
pub struct Recorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    /// (topic, encoding) -> channel id.
    channels: HashMap<(String, String), u16>,
    /// schema name -> schema id.
    schemas: HashMap<String, u16>,
    sequences: HashMap<u16, u32>,
    views: Views,
    limits: RateLimits,
    chunk_started_ns: Option<u64>,
    pub stats: RecordStats,
}

/// A file whose flush reaches the disk: each chunk the recorder cuts survives a power cut.
pub struct SyncedFile(File);

impl Write for SyncedFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.write(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.0.flush()?;
        self.0.sync_data()
    }
}

impl Seek for SyncedFile {
    fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
        self.0.seek(pos)
    }
}

impl Recorder<BufWriter<SyncedFile>> {
    /// Create (or truncate) `path`, adding the samples' `views`.
    pub fn create(path: &Path, views: Views) -> Result<Self> {
        let file = File::create(path).map_err(|source| RecordingError::Io {
            path: path.to_owned(),
            action: "create",
            source,
        })?;
        Self::new(BufWriter::new(SyncedFile(file)), views)
    }
}

impl<W: Write + Seek> Recorder<W> {
    pub fn new(sink: W, views: Views) -> Result<Self> {
        let writer = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("hexapod ", env!("CARGO_PKG_VERSION")))
            .create(sink)?;
        Ok(Self {
            writer,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            sequences: HashMap::new(),
            views,
            limits: RateLimits::default(),
            chunk_started_ns: None,
            stats: RecordStats::default(),
        })
    }

    /// Keep only what `limits` lets through (by default, every message).
    pub fn with_rate_limits(mut self, limits: RateLimits) -> Self {
        self.limits = limits;
        self
    }

    fn schema_id(&mut self, name: &str, encoding: &str, data: &[u8]) -> Result<u16> {
        if let Some(id) = self.schemas.get(name) {
            return Ok(*id);
        }
        let id = self.writer.add_schema(name, encoding, data)?;
        self.schemas.insert(name.to_owned(), id);
        Ok(id)
    }

    fn channel_id(&mut self, topic: &str, encoding: &str) -> Result<u16> {
        if let Some(id) = self.channels.get(&(topic.to_owned(), encoding.to_owned())) {
            return Ok(*id);
        }
        let (mime, schema) = match encoding.split_once(';') {
            Some((mime, schema)) => (mime, Some(schema)),
            None => (encoding, None),
        };
        let mut metadata = std::collections::BTreeMap::new();
        metadata.insert(ENCODING_KEY.to_owned(), encoding.to_owned());
        let known = schema.and_then(|s| messages::recording_schema_named(s).map(|r| (s, r)));
        let id = match known {
            Some((name, (wire, schema_encoding, data))) if wire.mime() == mime => {
                metadata.insert(SCHEMA_KEY.to_owned(), name.to_owned());
                let schema_id = self.schema_id(name, schema_encoding, &data)?;
                let message_encoding = wire.mcap_message_encoding();
                self.writer
                    .add_channel(schema_id, topic, message_encoding, &metadata)?
            }
            _ => self.unknown_channel(topic, mime, &metadata)?,
        };
        self.channels
            .insert((topic.to_owned(), encoding.to_owned()), id);
        self.stats.channels += 1;
        Ok(id)
    }

    /// A channel of samples whose type the stack does not know: kept as their bytes.
    fn unknown_channel(
        &mut self,
        topic: &str,
        mime: &str,
        metadata: &std::collections::BTreeMap<String, String>,
    ) -> Result<u16> {
        Ok(match mime {
            // JSON of a type we do not know: no schema, still JSON.
            "application/json" => self.writer.add_channel(0, topic, "json", metadata)?,
            // Anything else is kept as its bytes, the encoding in the metadata.
            _ => self.writer.add_channel(0, topic, mime, metadata)?,
        })
    }

    fn write(&mut self, channel_id: u16, payload: &[u8], log_time_ns: u64) -> Result<()> {
        let sequence = self.sequences.entry(channel_id).or_insert(0);
        *sequence = sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: *sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.writer.write_to_known_channel(&header, payload)?;
        self.stats.messages += 1;
        self.stats.bytes += payload.len() as u64;
        Ok(())
    }

    fn write_view(&mut self, view: &View, log_time_ns: u64) -> Result<()> {
        let key = (view.topic.to_owned(), String::new());
        let id = match self.channels.get(&key) {
            Some(id) => *id,
            None => {
                let schema = view.message.schema();
                let schema_id = self.schema_id(&schema.name, &schema.encoding, &schema.data)?;
                let id = self.writer.add_channel(
                    schema_id,
                    view.topic,
                    &ViewMessage::message_encoding(),
                    &Default::default(),
                )?;
                self.channels.insert(key, id);
                self.stats.channels += 1;
                id
            }
        };
        self.write(id, &view.message.encode(), log_time_ns)
    }

    /// Record one sample of `key` with its Zenoh `encoding` (e.g.
    /// `application/json;hexapod.RobotState`), and its Foxglove views.
    pub fn record(
        &mut self,
        key: &str,
        encoding: &str,
        payload: &[u8],
        log_time_ns: u64,
    ) -> Result<()> {
        if !self.limits.keep(key, log_time_ns) {
            self.stats.left_out += 1;
            return self.cut_if_due(log_time_ns);
        }
        let id = self.channel_id(key, encoding)?;
        self.write(id, payload, log_time_ns)?;
        // Views are best effort: a sample that does not decode is still recorded as it came.
        for view in self.views.of(encoding, payload) {
            self.write_view(&view, log_time_ns)?;
        }
        self.chunk_started_ns.get_or_insert(log_time_ns);
        self.cut_if_due(log_time_ns)
    }

    /// Cut the open chunk if it is [`CHUNK_PERIOD_S`] old at `now_ns` (the log times' clock),
    /// though no sample has come since: a quiet key must not hold its last second back.
    pub fn cut_if_due(&mut self, now_ns: u64) -> Result<()> {
        if self
            .chunk_started_ns
            .is_some_and(|t| now_ns.saturating_sub(t) as f64 >= CHUNK_PERIOD_S * 1e9)
        {
            self.writer.flush()?;
            self.chunk_started_ns = None;
        }
        Ok(())
    }

    /// Write the summary and close the file.
    pub fn finish(mut self) -> Result<RecordStats> {
        self.writer.finish()?;
        Ok(self.stats)
    }
}

/// One message of a recording, as replay needs it; the payload borrows the file's bytes (a
/// walk's recording is gigabytes: it is read once, not copied per message).
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded<'a> {
    pub topic: String,
    /// The Zenoh encoding it was published with.
    pub encoding: String,
    pub log_time_ns: u64,
    pub payload: std::borrow::Cow<'a, [u8]>,
}

/// The bytes of a recording file.
pub fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| RecordingError::Io {
        path: path.to_owned(),
        action: "read",
        source,
    })
}

/// The samples of a recording (`bytes`, read from `path`) as they were published (its Foxglove
/// views left out), in log time order.
pub fn read_samples<'a>(bytes: &'a [u8], path: &Path) -> Result<Vec<Recorded<'a>>> {
    let mut out = Vec::new();
    let mut legacy_refused = 0u64;
    let stream = Messages::new(bytes).map_err(|source| RecordingError::NotMcap {
        path: path.to_owned(),
        source,
    })?;
    for message in stream {
        let message = match message {
            Ok(message) => message,
            // A recorder killed mid-chunk leaves a torn end: keep what came before it.
            Err(e) if !out.is_empty() => {
                tracing::warn!("{}: stopped at a damaged record: {e}", path.display());
                break;
            }
            Err(source) => {
                return Err(RecordingError::Damaged {
                    path: path.to_owned(),
                    source,
                })
            }
        };
        let Some(encoding) = message.channel.metadata.get(ENCODING_KEY) else {
            continue;
        };
        let topic = message.channel.topic.clone();
        let sample = match messages::upgrade_legacy(encoding, &message.data) {
            Ok(None) => Recorded {
                topic,
                encoding: encoding.clone(),
                log_time_ns: message.log_time,
                payload: message.data,
            },
            Ok(Some((encoding, payload))) => Recorded {
                topic,
                encoding,
                log_time_ns: message.log_time,
                payload: payload.into(),
            },
            // Replayed as it is, a sample that does not decode would be refused by every node
            // that takes it; say so once here and leave it out.
            Err(e) => {
                legacy_refused += 1;
                if legacy_refused == 1 {
                    tracing::warn!(
                        "{}: {topic} at {} ns: {e}",
                        path.display(),
                        message.log_time
                    );
                }
                continue;
            }
        };
        out.push(sample);
    }
    out.sort_by_key(|m| m.log_time_ns);
    if legacy_refused > 0 {
        tracing::warn!(
            "{}: {legacy_refused} JSON bulk samples of an older recording did not decode and are left out",
            path.display()
        );
    }
    if out.is_empty() {
        return Err(RecordingError::NoSamples {
            path: path.to_owned(),
        });
    }
    Ok(out)
}

/// What [`recover`] saved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recovered {
    pub messages: u64,
    /// Where reading stopped, when it stopped at a damaged record rather than the end.
    pub damaged: Option<String>,
}

/// Rewrite what `bytes` (read from `path`: a recording cut short: a recorder killed, a power cut) holds up to its
/// first damaged record into `sink` as a whole MCAP file, summary and all: every message with
/// its channel and schema, in the order written.
pub fn recover<W: Write + Seek>(bytes: &[u8], path: &Path, sink: W) -> Result<Recovered> {
    let mut writer = mcap::WriteOptions::new()
        .profile("")
        .library(concat!(
            "hexapod ",
            env!("CARGO_PKG_VERSION"),
            " (recovered)"
        ))
        .create(sink)?;
    let mut recovered = Recovered {
        messages: 0,
        damaged: None,
    };
    let stream = Messages::new(bytes).map_err(|source| RecordingError::NotMcap {
        path: path.to_owned(),
        source,
    })?;
    for message in stream {
        match message {
            Ok(message) => {
                writer.write(&message)?;
                recovered.messages += 1;
            }
            Err(e) if recovered.messages == 0 => return Err(RecordingError::NothingToRecover(e)),
            Err(e) => {
                recovered.damaged = Some(e.to_string());
                break;
            }
        }
    }
    writer.finish()?;
    Ok(recovered)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hexapod_model::messages::{encode, encode_json, Header, Message, RobotState, GROUND_FRAME};
    use std::io::Cursor;

    use crate::testing::robot_state as state;

    #[test]
    fn a_limited_topic_is_kept_at_its_rate_and_the_others_whole() {
        let config = RecordConfig {
            max_rate_hz: [("sensors/depth/image".to_owned(), 2.0)].into(),
        };
        let mut limits = RateLimits::from_config(&config);
        let ms = 1_000_000;
        // Images at 10 Hz, a little early or late each time, for 10 s: 2 Hz kept.
        let image = "hexapod/r1/sensors/depth/image";
        let kept: Vec<u64> = (0..100u64)
            .map(|k| k * 100 * ms + [0, 3, 1, 4, 2][(k % 5) as usize] * ms)
            .filter(|t| limits.keep(image, *t))
            .collect();
        assert_eq!(kept.len(), 20, "{kept:?}");
        assert!(kept
            .windows(2)
            .all(|w| (w[1] - w[0]) >= 400 * ms && (w[1] - w[0]) <= 600 * ms));
        // Another robot's images have their own schedule; other topics and keys go in whole.
        assert!(limits.keep("hexapod/r2/sensors/depth/image", 10_000 * ms));
        assert!((0..50).all(|k| limits.keep("hexapod/r1/servo/state", k * ms)));
        assert!(limits.keep("hexapod/r1/can/vcan0", 0));
        // After a gap the schedule starts again from the next message.
        assert!(limits.keep(image, 60_000 * ms));
        assert!(!limits.keep(image, 60_400 * ms));
        assert!(limits.keep(image, 60_500 * ms));
    }

    #[test]
    fn the_recorder_counts_what_the_limits_leave_out() {
        let mut sink = std::io::Cursor::new(Vec::new());
        let config = RecordConfig {
            max_rate_hz: [("servo/state".to_owned(), 1.0)].into(),
        };
        let mut recorder = Recorder::new(&mut sink, Views::default())
            .unwrap()
            .with_rate_limits(RateLimits::from_config(&config));
        let encoding = messages::encoding::<RobotState>();
        for k in 0..10u64 {
            let payload = messages::encode(&state(k));
            recorder
                .record(
                    "hexapod/r1/servo/state",
                    &encoding,
                    &payload,
                    k * 250_000_000,
                )
                .unwrap();
        }
        let stats = recorder.finish().unwrap();
        // States at 0, 1 and 2 s kept, each with its /tf and /scene/support views; seven left
        // out.
        assert_eq!((stats.messages, stats.left_out), (9, 7));
    }

    #[test]
    fn samples_round_trip_with_their_encodings_and_the_views_are_added() {
        let mut sink = Cursor::new(Vec::new());
        let mut recorder = Recorder::new(&mut sink, Views::default()).unwrap();
        let key = "hexapod/r1/servo/state";
        let encoding = format!("application/json;{}", RobotState::SCHEMA);
        for (k, t) in [10u64, 2_000_000_000, 2_500_000_000].iter().enumerate() {
            let payload = encode(&state(k as u64));
            recorder.record(key, &encoding, &payload, *t).unwrap();
        }
        recorder
            .record("hexapod/r1/other", "text/plain", b"hello", 3_000_000_000)
            .unwrap();
        let stats = recorder.finish().unwrap();
        assert_eq!(
            stats.messages,
            3 + 3 + 3 + 1,
            "3 states, 3 transforms, 3 support polygons, 1 text"
        );
        let bytes = sink.into_inner();

        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let topics: std::collections::BTreeSet<_> =
            summary.channels.values().map(|c| c.topic.clone()).collect();
        assert_eq!(
            topics,
            [
                "/scene/support",
                "/tf",
                "hexapod/r1/other",
                "hexapod/r1/servo/state"
            ]
            .map(String::from)
            .into()
        );
        let state_channel = summary.channels.values().find(|c| c.topic == key).unwrap();
        let schema = state_channel.schema.as_ref().unwrap();
        assert_eq!(schema.name, RobotState::SCHEMA);
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(state_channel.message_encoding, "json");
        let json: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
        assert!(json["properties"]["body_pose"].is_object(), "{json}");
        let tf = summary
            .channels
            .values()
            .find(|c| c.topic == "/tf")
            .unwrap();
        let tf_schema = tf.schema.as_ref().unwrap();
        assert_eq!(tf_schema.name, "foxglove.FrameTransform");
        assert_eq!(tf_schema.encoding, "protobuf");
        assert_eq!(tf.message_encoding, "protobuf");

        // The transform carries the body pose: yaw 0.5 about z.
        let stream = mcap::MessageStream::new(&bytes).unwrap();
        let first_tf = stream
            .map(Result::unwrap)
            .find(|m| m.channel.topic == "/tf")
            .unwrap();
        use foxglove::Decode;
        let tf = foxglove::messages::FrameTransform::decode(&first_tf.data[..]).unwrap();
        assert_eq!(tf.parent_frame_id, "ground");
        assert_eq!(tf.child_frame_id, "body");
        assert_eq!(tf.translation.unwrap().y, 2.0);
        let rotation = tf.rotation.unwrap();
        let (w, z) = (rotation.w, rotation.z);
        assert!((w - 0.25f64.cos()).abs() < 1e-12 && (z - 0.25f64.sin()).abs() < 1e-12);

        // A chunk was cut after a second of log time: more than one chunk.
        assert!(
            summary.chunk_indexes.len() >= 2,
            "{}",
            summary.chunk_indexes.len()
        );
    }

    #[test]
    fn a_recording_cut_short_is_recovered_up_to_its_last_cut_chunk() {
        let key = "hexapod/r1/servo/state";
        let encoding = format!("application/json;{}", RobotState::SCHEMA);
        let mut sink = Cursor::new(Vec::new());
        let mut recorder = Recorder::new(&mut sink, Views::default()).unwrap();
        // Ten samples a second for 3.5 s (a chunk is cut with the sample a second after it
        // began: 0-1.0 s, 1.1-2.1 s, 2.2-3.2 s); a second after the open chunk began (3.3 s),
        // the clock cuts it though no sample came; then two more samples, in the open chunk
        // when the recorder is killed.
        let s = 1_000_000_000u64;
        for k in 0..35u64 {
            recorder
                .record(key, &encoding, &encode(&state(k)), k * s / 10)
                .unwrap();
        }
        recorder.cut_if_due(4 * s).unwrap();
        recorder.cut_if_due(4 * s + s / 2).unwrap();
        for k in 35..37u64 {
            recorder
                .record(key, &encoding, &encode(&state(k)), 4 * s + s / 2 + k)
                .unwrap();
        }
        // Killed: no summary, no footer, the open chunk never written.
        std::mem::forget(recorder);
        let torn = sink.into_inner();
        assert!(
            mcap::Summary::read(&torn).is_err(),
            "a torn file has no summary"
        );
        let mut fixed = Cursor::new(Vec::new());
        let recovered = recover(&torn, Path::new("torn.mcap"), &mut fixed).unwrap();
        // Every state sample and its /tf and /scene/support views up to the clock's cut.
        assert_eq!(recovered.messages, 3 * 35);
        let bytes = fixed.into_inner();
        let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
        assert_eq!(summary.stats.unwrap().message_count, 105);
        let states: Vec<u64> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(Result::unwrap)
            .filter(|m| m.channel.topic == key)
            .map(|m| {
                let st: RobotState = serde_json::from_slice(&m.data).unwrap();
                st.header.seq
            })
            .collect();
        assert_eq!(states, (0..35).collect::<Vec<_>>());
        // Not MCAP at all: an error, not a panic.
        assert!(recover(
            b"not a recording",
            Path::new("x.mcap"),
            Cursor::new(Vec::new())
        )
        .is_err());
    }

    fn map(seq: u64) -> messages::ElevationMap {
        let header = Header::new(messages::Time { sec: 2, nsec: 5 }, seq, GROUND_FRAME);
        let cells = [
            [0.1f32, 1e-4],
            [f32::NAN, f32::NAN],
            [0.3, 2e-4],
            [0.4, 3e-4],
        ];
        messages::ElevationMap(messages::Grid::pack(
            header,
            (1.0, -0.5),
            0.02,
            2,
            ["height", "variance"],
            cells,
        ))
    }

    #[test]
    fn grids_are_recorded_as_foxglove_protobuf_with_the_descriptor_set() {
        use messages::ElevationMap;
        let mut sink = Cursor::new(Vec::new());
        let mut recorder = Recorder::new(&mut sink, Views::default()).unwrap();
        let key = "hexapod/r1/perception/elevation_map";
        let encoding = messages::encoding::<ElevationMap>();
        assert_eq!(encoding, "application/protobuf;foxglove.Grid");
        recorder
            .record(key, &encoding, &encode(&map(7)), 1)
            .unwrap();
        recorder.finish().unwrap();
        let bytes = sink.into_inner();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let channel = summary.channels.values().find(|c| c.topic == key).unwrap();
        assert_eq!(channel.message_encoding, "protobuf");
        let schema = channel.schema.as_ref().unwrap();
        assert_eq!(
            (schema.name.as_str(), schema.encoding.as_str()),
            ("foxglove.Grid", "protobuf")
        );
        // A FileDescriptorSet naming foxglove/Grid.proto and the package `foxglove`.
        let text = String::from_utf8_lossy(&schema.data);
        assert!(
            text.contains("foxglove/Grid.proto") && text.contains("foxglove"),
            "{text}"
        );
        // Read back, it is the map (the seq travels beside the payload, not in the recording).
        let samples = read_samples(&bytes, Path::new("test.mcap")).unwrap();
        let back: ElevationMap =
            messages::decode(&samples[0].payload, Some("foxglove.Grid")).unwrap();
        let mut expected = map(7);
        expected.0.header.seq = 0;
        assert_eq!(encode_json(&back), encode_json(&expected));
    }

    #[test]
    fn an_older_recordings_json_maps_are_read_as_protobuf_and_a_broken_one_is_left_out() {
        let mut sink = Cursor::new(Vec::new());
        let mut recorder = Recorder::new(&mut sink, Views::default()).unwrap();
        let key = "hexapod/r1/perception/elevation_map";
        let legacy = "application/json;hexapod.ElevationMap";
        recorder
            .record(key, legacy, &encode_json(&map(3)), 1)
            .unwrap();
        recorder
            .record(key, legacy, b"{\"not\": \"a map\"}", 2)
            .unwrap();
        recorder
            .record(
                "hexapod/r1/servo/state",
                &messages::encoding::<RobotState>(),
                &encode(&state(1)),
                3,
            )
            .unwrap();
        recorder.finish().unwrap();
        let bytes = sink.into_inner();
        let samples = read_samples(&bytes, Path::new("old.mcap")).unwrap();
        assert_eq!(
            samples.len(),
            2,
            "the map and the state; the broken map left out"
        );
        assert_eq!(samples[0].encoding, "application/protobuf;foxglove.Grid");
        let back: messages::ElevationMap =
            messages::decode(&samples[0].payload, Some("foxglove.Grid")).unwrap();
        assert_eq!(back.0.data, map(3).0.data);
        assert_eq!(samples[1].encoding, "application/json;hexapod.RobotState");
    }
}
