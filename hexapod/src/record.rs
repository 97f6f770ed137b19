//! Recording Zenoh samples into MCAP (`hexapod record`, `hexapod sim --record`) and playing
//! recordings back (`hexapod replay`).
//!
//! Every sample goes into a channel named by its key expression. JSON samples of the stack's
//! message types carry their JSON Schema (schema encoding `jsonschema`, message encoding
//! `json`); the cloud and the grids are named by the Foxglove schema whose layout they have
//! (`foxglove.PointCloud`, `foxglove.Grid`), so Foxglove draws them as they are. Each channel's
//! metadata keeps the sample's Zenoh encoding, which replay publishes again. Views for Foxglove
//! are added beside them: `/tf` (`foxglove.FrameTransform`, the estimated and the true body) and
//! `/scene/robot`, `/scene/plan` (`foxglove.SceneUpdate`).
//!
//! Chunks are cut at least every [`CHUNK_PERIOD_S`] (of the wall clock, whether samples come or
//! not), and each cut is flushed to the disk (`fdatasync`), so a killed recorder or a power cut
//! loses at most the last second: [`recover`] rewrites what a file holds up to its torn end as a
//! whole MCAP file with its summary.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use anyhow::{bail, Context, Result};
use hexapod_model::messages::{self, Message, RobotState, SimTruth, StepPlan};
use hexapod_model::RobotModel;
use serde::Serialize;

use crate::foxglove;

/// The longest a chunk stays open, seconds of log time.
pub const CHUNK_PERIOD_S: f64 = 1.0;
/// Channel metadata key holding the Zenoh encoding of the samples.
pub const ENCODING_KEY: &str = "zenoh_encoding";
/// Channel metadata key holding the stack's own schema name.
pub const SCHEMA_KEY: &str = "hexapod_schema";

/// The Foxglove schema whose layout a message type has, if any.
fn foxglove_schema(schema: &str) -> Option<&'static str> {
    match schema {
        s if s == messages::PointCloud::SCHEMA => Some("foxglove.PointCloud"),
        s if s == messages::ElevationMap::SCHEMA || s == messages::CostMap::SCHEMA => {
            Some("foxglove.Grid")
        }
        _ => None,
    }
}

/// Counts of what a recording holds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecordStats {
    pub messages: u64,
    pub bytes: u64,
    pub channels: u64,
}

/// An MCAP file being written.
pub struct Recorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    /// (topic, encoding) -> channel id.
    channels: HashMap<(String, String), u16>,
    /// schema name -> schema id.
    schemas: HashMap<String, u16>,
    sequences: HashMap<u16, u32>,
    model: Option<RobotModel>,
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
    /// Create (or truncate) `path`. With `model`, the robot is drawn in `/scene/robot`.
    pub fn create(path: &Path, model: Option<RobotModel>) -> Result<Self> {
        let file =
            File::create(path).with_context(|| format!("{}: cannot create", path.display()))?;
        Self::new(BufWriter::new(SyncedFile(file)), model)
            .with_context(|| format!("{}: cannot start the recording", path.display()))
    }
}

impl<W: Write + Seek> Recorder<W> {
    pub fn new(sink: W, model: Option<RobotModel>) -> Result<Self> {
        let writer = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("hexapod ", env!("CARGO_PKG_VERSION")))
            .create(sink)?;
        Ok(Self {
            writer,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            sequences: HashMap::new(),
            model,
            chunk_started_ns: None,
            stats: RecordStats::default(),
        })
    }

    fn schema_id(&mut self, name: &str, schema: &serde_json::Value) -> Result<u16> {
        if let Some(id) = self.schemas.get(name) {
            return Ok(*id);
        }
        let data = serde_json::to_vec(schema)?;
        let id = self.writer.add_schema(name, "jsonschema", &data)?;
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
        let known = schema.and_then(|s| messages::json_schema_named(s).map(|json| (s, json)));
        let id = match (mime, known) {
            ("application/json", Some((name, json))) => {
                metadata.insert(SCHEMA_KEY.to_owned(), name.to_owned());
                let mcap_name = foxglove_schema(name).unwrap_or(name);
                let schema_id = self.schema_id(mcap_name, &json)?;
                self.writer
                    .add_channel(schema_id, topic, "json", &metadata)?
            }
            // JSON of a type we do not know: no schema, still JSON.
            ("application/json", None) => self.writer.add_channel(0, topic, "json", &metadata)?,
            // Anything else is kept as its bytes, the encoding in the metadata.
            _ => self.writer.add_channel(0, topic, mime, &metadata)?,
        };
        self.channels
            .insert((topic.to_owned(), encoding.to_owned()), id);
        self.stats.channels += 1;
        Ok(id)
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

    fn write_view<T: Serialize + schemars::JsonSchema>(
        &mut self,
        topic: &str,
        view: &T,
        log_time_ns: u64,
    ) -> Result<()> {
        let key = (topic.to_owned(), String::new());
        let id = match self.channels.get(&key) {
            Some(id) => *id,
            None => {
                let (name, schema) = foxglove::schema_of::<T>();
                let schema_id = self.schema_id(&name, &schema)?;
                let id = self
                    .writer
                    .add_channel(schema_id, topic, "json", &Default::default())?;
                self.channels.insert(key, id);
                self.stats.channels += 1;
                id
            }
        };
        self.write(id, &serde_json::to_vec(view)?, log_time_ns)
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
        let id = self.channel_id(key, encoding)?;
        self.write(id, payload, log_time_ns)?;
        let schema = encoding.split_once(';').map(|(_, s)| s);
        // Views are best effort: a sample that does not decode is still recorded as it came.
        match schema {
            Some(RobotState::SCHEMA) => {
                if let Ok(state) = messages::decode::<RobotState>(payload, schema) {
                    self.write_view("/tf", &foxglove::state_transform(&state), log_time_ns)?;
                    if let Some(model) = &self.model {
                        let scene = foxglove::robot_scene(&state, model);
                        self.write_view("/scene/robot", &scene, log_time_ns)?;
                    }
                }
            }
            Some(SimTruth::SCHEMA) => {
                if let Ok(truth) = messages::decode::<SimTruth>(payload, schema) {
                    self.write_view("/tf", &foxglove::truth_transform(&truth), log_time_ns)?;
                }
            }
            Some(StepPlan::SCHEMA) => {
                if let Ok(plan) = messages::decode::<StepPlan>(payload, schema) {
                    self.write_view("/scene/plan", &foxglove::plan_scene(&plan), log_time_ns)?;
                }
            }
            _ => {}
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
    std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))
}

/// The samples of a recording (`bytes`, read from `path`) as they were published (its Foxglove
/// views left out), in log time order.
pub fn read_samples<'a>(bytes: &'a [u8], path: &Path) -> Result<Vec<Recorded<'a>>> {
    let mut out = Vec::new();
    for message in mcap::MessageStream::new(bytes)
        .with_context(|| format!("{}: not an MCAP file", path.display()))?
    {
        let message = match message {
            Ok(message) => message,
            // A recorder killed mid-chunk leaves a torn end: keep what came before it.
            Err(e) if !out.is_empty() => {
                tracing::warn!("{}: stopped at a damaged record: {e}", path.display());
                break;
            }
            Err(e) => bail!("{}: a damaged record: {e}", path.display()),
        };
        let Some(encoding) = message.channel.metadata.get(ENCODING_KEY) else {
            continue;
        };
        out.push(Recorded {
            topic: message.channel.topic.clone(),
            encoding: encoding.clone(),
            log_time_ns: message.log_time,
            payload: message.data,
        });
    }
    out.sort_by_key(|m| m.log_time_ns);
    if out.is_empty() {
        bail!("{}: no recorded samples", path.display());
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

/// Rewrite what `bytes` (a recording cut short: a recorder killed, a power cut) holds up to its
/// first damaged record into `sink` as a whole MCAP file, summary and all: every message with
/// its channel and schema, in the order written.
pub fn recover<W: Write + Seek>(bytes: &[u8], sink: W) -> Result<Recovered> {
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
    for message in mcap::MessageStream::new(bytes).context("not an MCAP file")? {
        match message {
            Ok(message) => {
                writer.write(&message)?;
                recovered.messages += 1;
            }
            Err(e) if recovered.messages == 0 => bail!("no message to recover: {e}"),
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
    use hexapod_model::messages::{encode, Header, GROUND_FRAME};
    use std::io::Cursor;

    fn state(seq: u64) -> RobotState {
        RobotState {
            header: Header::new(messages::Time { sec: 1, nsec: 0 }, seq, GROUND_FRAME),
            screws_m: [[0.9; 3]; 6],
            feet_body_m: [[0.6, 0.2, -0.7]; 6],
            contacts: [true; 6],
            body_pose: hexapod_model::BodyPose::new(
                nalgebra::Vector3::new(1.0, 2.0, 0.8),
                hexapod_model::YawPitchRoll::new(0.5, 0.0, 0.0),
            ),
            step_index: 3,
            phase: messages::StepPhase::Holding,
        }
    }

    #[test]
    fn samples_round_trip_with_their_encodings_and_the_views_are_added() {
        let mut sink = Cursor::new(Vec::new());
        let mut recorder = Recorder::new(&mut sink, None).unwrap();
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
        assert_eq!(stats.messages, 3 + 3 + 1, "3 states, 3 transforms, 1 text");
        let bytes = sink.into_inner();

        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let topics: std::collections::BTreeSet<_> =
            summary.channels.values().map(|c| c.topic.clone()).collect();
        assert_eq!(
            topics,
            ["/tf", "hexapod/r1/other", "hexapod/r1/servo/state"]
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
        assert_eq!(tf.schema.as_ref().unwrap().name, "foxglove.FrameTransform");

        // The transform carries the body pose: yaw 0.5 about z.
        let stream = mcap::MessageStream::new(&bytes).unwrap();
        let first_tf = stream
            .map(Result::unwrap)
            .find(|m| m.channel.topic == "/tf")
            .unwrap();
        let tf: serde_json::Value = serde_json::from_slice(&first_tf.data).unwrap();
        assert_eq!(tf["parent_frame_id"], "ground");
        assert_eq!(tf["child_frame_id"], "body");
        assert_eq!(tf["translation"]["y"], 2.0);
        let w = tf["rotation"]["w"].as_f64().unwrap();
        let z = tf["rotation"]["z"].as_f64().unwrap();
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
        let mut recorder = Recorder::new(&mut sink, None).unwrap();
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
        let recovered = recover(&torn, &mut fixed).unwrap();
        // Every state sample and its /tf view up to the clock's cut.
        assert_eq!(recovered.messages, 2 * 35);
        let bytes = fixed.into_inner();
        let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
        assert_eq!(summary.stats.unwrap().message_count, 70);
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
        assert!(recover(b"not a recording", Cursor::new(Vec::new())).is_err());
    }

    #[test]
    fn grids_and_clouds_are_named_by_their_foxglove_layouts() {
        assert_eq!(
            foxglove_schema(messages::ElevationMap::SCHEMA),
            Some("foxglove.Grid")
        );
        assert_eq!(
            foxglove_schema(messages::PointCloud::SCHEMA),
            Some("foxglove.PointCloud")
        );
        assert_eq!(foxglove_schema(RobotState::SCHEMA), None);
    }
}
