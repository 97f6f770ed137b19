//! The core of `hexapod monitor`: per key expression, the rate, bandwidth, last sequence number,
//! age and sequence gaps of its samples, and whether the process that publishes it holds its
//! liveliness token. Pure: samples, tokens and times in, a table out.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use hexapod_model::keys::{parse_topic, Keys, Process};
use serde::Deserialize;

/// The sequence number wherever a message's envelope is: nested as `header` or, in Foxglove's
/// layouts, at the root. The rest of the payload is skipped unread.
#[derive(Deserialize)]
struct Envelope {
    seq: Option<u64>,
    header: Option<Sequenced>,
}

#[derive(Deserialize)]
struct Sequenced {
    seq: Option<u64>,
}

/// The sequence number of a JSON message payload, if it has one.
pub fn sequence_number(payload: &[u8]) -> Option<u64> {
    let envelope = serde_json::from_slice::<Envelope>(payload).ok()?;
    envelope.header.and_then(|h| h.seq).or(envelope.seq)
}

/// A sample's sequence number: the one beside its payload (a protobuf message's), else the
/// one inside a JSON payload.
fn sample_sequence(encoding: &str, payload: &[u8], seq_beside: Option<u64>) -> Option<u64> {
    seq_beside.or_else(|| {
        encoding
            .starts_with("application/json")
            .then(|| sequence_number(payload))
            .flatten()
    })
}

/// What is known of one key expression.
#[derive(Debug, Clone, Default)]
struct KeyStats {
    samples: u64,
    /// Receipt time and size of the samples inside the rate window, oldest first.
    recent: VecDeque<(u64, usize)>,
    last_ns: u64,
    last_seq: Option<u64>,
    /// Sequence numbers skipped (a publisher that restarts numbering is not a gap).
    gaps: u64,
    /// The Zenoh encoding of the newest sample.
    encoding: String,
}

/// One row of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub key: String,
    /// Whether the publishing process's liveliness token is there; `None` for keys no single
    /// process publishes (virtual CAN buses, others').
    pub alive: Option<bool>,
    pub rate_hz: f64,
    pub bandwidth_bytes_s: f64,
    pub last_seq: Option<u64>,
    pub age_s: f64,
    pub gaps: u64,
    pub samples: u64,
    /// The Zenoh encoding of the newest sample (`application/protobuf;foxglove.Grid`).
    pub encoding: String,
}

/// Statistics of every key seen, over a sliding window.
#[derive(Debug, Clone)]
pub struct Monitor {
    window_ns: u64,
    keys: BTreeMap<String, KeyStats>,
    alive: BTreeSet<String>,
}

impl Monitor {
    /// Rates and bandwidths over the last `window_s` seconds.
    pub fn new(window_s: f64) -> Self {
        Self {
            window_ns: (window_s.max(1e-3) * 1e9) as u64,
            keys: BTreeMap::new(),
            alive: BTreeSet::new(),
        }
    }

    /// A sample on `key` in `encoding` received at `now_ns`, with the sequence number that
    /// travelled beside its payload, if any.
    pub fn sample(
        &mut self,
        key: &str,
        encoding: &str,
        payload: &[u8],
        seq_beside: Option<u64>,
        now_ns: u64,
    ) {
        let stats = self.keys.entry(key.to_owned()).or_default();
        stats.samples += 1;
        stats.recent.push_back((now_ns, payload.len()));
        stats.last_ns = now_ns;
        if stats.encoding != encoding {
            encoding.clone_into(&mut stats.encoding);
        }
        if let Some(seq) = sample_sequence(encoding, payload, seq_beside) {
            if let Some(last) = stats.last_seq {
                if seq > last + 1 {
                    stats.gaps += seq - last - 1;
                }
            }
            stats.last_seq = Some(seq);
        }
    }

    /// A liveliness token appeared (`alive`) or went away.
    pub fn liveliness(&mut self, token: &str, alive: bool) {
        if alive {
            self.alive.insert(token.to_owned());
        } else {
            self.alive.remove(token);
        }
    }

    /// The liveliness tokens held now.
    pub fn tokens(&self) -> impl Iterator<Item = &str> {
        self.alive.iter().map(String::as_str)
    }

    /// The table at `now_ns`, by key.
    pub fn rows(&mut self, now_ns: u64) -> Vec<Row> {
        let window_ns = self.window_ns;
        let alive = &self.alive;
        self.keys
            .iter_mut()
            .map(|(key, stats)| {
                while stats
                    .recent
                    .front()
                    .is_some_and(|(t, _)| now_ns.saturating_sub(*t) > window_ns)
                {
                    stats.recent.pop_front();
                }
                let window_s = window_ns as f64 / 1e9;
                // An operator holds no liveliness token: a person, not a process.
                let publisher = parse_topic(key)
                    .filter(|(_, topic)| topic.publisher() != Process::Operator)
                    .and_then(|(robot, topic)| {
                        Keys::new(robot).ok().map(|k| k.alive(topic.publisher()))
                    });
                Row {
                    key: key.clone(),
                    alive: publisher.map(|token| alive.contains(&token)),
                    rate_hz: stats.recent.len() as f64 / window_s,
                    bandwidth_bytes_s: stats.recent.iter().map(|(_, b)| *b as f64).sum::<f64>()
                        / window_s,
                    last_seq: stats.last_seq,
                    age_s: now_ns.saturating_sub(stats.last_ns) as f64 / 1e9,
                    gaps: stats.gaps,
                    samples: stats.samples,
                    encoding: stats.encoding.clone(),
                }
            })
            .collect()
    }
}

/// A byte rate for people: B/s, kB/s, MB/s.
fn bytes_per_s(b: f64) -> String {
    if b >= 1e6 {
        format!("{:.1} MB/s", b / 1e6)
    } else if b >= 1e3 {
        format!("{:.1} kB/s", b / 1e3)
    } else {
        format!("{b:.0} B/s")
    }
}

/// The table as text: one line per key, and the processes whose tokens are held.
pub fn render(rows: &[Row], tokens: &[&str]) -> String {
    let width = rows.iter().map(|r| r.key.len()).max().unwrap_or(3).max(3);
    let mut out = format!(
        "{:<width$}  {:>5}  {:>8}  {:>11}  {:>9}  {:>8}  {:>6}  encoding\n",
        "key", "alive", "rate", "bandwidth", "last seq", "age", "gaps"
    );
    for r in rows {
        let alive = match r.alive {
            Some(true) => "yes",
            Some(false) => "NO",
            None => "-",
        };
        let seq = r.last_seq.map_or("-".to_owned(), |s| s.to_string());
        out.push_str(&format!(
            "{:<width$}  {:>5}  {:>6.1}Hz  {:>11}  {:>9}  {:>7.2}s  {:>6}  {}\n",
            r.key,
            alive,
            r.rate_hz,
            bytes_per_s(r.bandwidth_bytes_s),
            seq,
            r.age_s,
            r.gaps,
            r.encoding
        ));
    }
    out.push_str(&format!("alive: {}\n", tokens.join(" ")));
    out
}

/// One session of a hub, as `hexapod monitor --links` shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkRow {
    pub hub: String,
    pub zid: String,
    pub whatami: String,
    /// The program and process on the other side, from its admin space, if it answered.
    pub name: Option<String>,
    pub pid: Option<u32>,
    pub host: Option<String>,
    /// Each link's protocol and remote address (`tcp/127.0.0.1:43122`).
    pub links: Vec<String>,
    pub since_s: Option<f64>,
}

/// The rows of every hub's sessions, joined with what each client says of itself.
pub fn link_rows(
    routers: &[hexapod_node::hub::RouterInfo],
    clients: &[hexapod_node::hub::ClientInfo],
    now_ms: u64,
) -> Vec<LinkRow> {
    use hexapod_node::hub::metadata_of;
    let mut rows = Vec::new();
    for router in routers {
        let hub = metadata_of(&router.metadata).map_or(short_zid(&router.zid), |m| {
            format!("{} ({})", short_zid(&router.zid), m.host)
        });
        for session in &router.sessions {
            let metadata = clients
                .iter()
                .find(|c| c.zid == session.peer)
                .and_then(|c| metadata_of(&c.metadata));
            rows.push(LinkRow {
                hub: hub.clone(),
                zid: short_zid(&session.peer),
                whatami: session.whatami.clone(),
                name: metadata.as_ref().map(|m| m.name.clone()),
                pid: metadata.as_ref().map(|m| m.pid),
                host: metadata.as_ref().map(|m| m.host.clone()),
                links: session.links.iter().map(|l| l.dst.clone()).collect(),
                since_s: metadata
                    .as_ref()
                    .map(|m| now_ms.saturating_sub(m.started_unix_ms) as f64 / 1e3),
            });
        }
    }
    rows.sort_by(|a, b| (&a.hub, &a.name, &a.zid).cmp(&(&b.hub, &b.name, &b.zid)));
    rows
}

/// Zenoh ids are 32 hex digits; eight tell them apart.
fn short_zid(zid: &str) -> String {
    zid.chars().take(8).collect()
}

/// The table of sessions.
pub fn render_links(rows: &[LinkRow]) -> String {
    let name_width = rows
        .iter()
        .filter_map(|r| r.name.as_ref().map(String::len))
        .max()
        .unwrap_or(4)
        .max(4);
    let mut out = format!(
        "{:<20}  {:<8}  {:<6}  {:<name_width$}  {:>7}  {:<10}  {:>9}  links\n",
        "hub", "zid", "kind", "name", "pid", "host", "since"
    );
    for r in rows {
        out.push_str(&format!(
            "{:<20}  {:<8}  {:<6}  {:<name_width$}  {:>7}  {:<10}  {:>9}  {}\n",
            r.hub,
            r.zid,
            r.whatami,
            r.name.as_deref().unwrap_or("?"),
            r.pid.map_or("-".into(), |p| p.to_string()),
            r.host.as_deref().unwrap_or("-"),
            r.since_s.map_or("-".into(), duration),
            r.links.join(" "),
        ));
    }
    if rows.is_empty() {
        out.push_str("(no sessions: is a hub running, with its admin space readable?)\n");
    }
    out
}

/// `3h02m`, `4m10s`, `12.5s`.
fn duration(s: f64) -> String {
    let whole = s as u64;
    match whole {
        0..60 => format!("{s:.1}s"),
        60..3600 => format!("{}m{:02}s", whole / 60, whole % 60),
        _ => format!("{}h{:02}m", whole / 3600, (whole % 3600) / 60),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn links_join_the_hub_sessions_with_what_each_client_says_of_itself() {
        let routers: Vec<hexapod_node::hub::RouterInfo> = serde_json::from_str(
            r#"[{"zid": "aaaaaaaa11112222", "locators": ["tcp/127.0.0.1:7447"],
                 "metadata": {"name": "hexapod sim", "pid": 10, "host": "robot", "started_unix_ms": 0},
                 "sessions": [
                   {"peer": "bbbbbbbb3333", "whatami": "client",
                    "links": [{"src": "tcp/127.0.0.1:7447", "dst": "tcp/127.0.0.1:50000"}]},
                   {"peer": "cccccccc4444", "whatami": "client",
                    "links": [{"src": "tls/10.0.0.1:7447", "dst": "tls/10.0.0.2:41000"}]}
                 ]}]"#,
        )
        .unwrap();
        let clients: Vec<hexapod_node::hub::ClientInfo> = serde_json::from_str(
            r#"[{"zid": "bbbbbbbb3333",
                 "metadata": {"name": "hexapod-servo", "pid": 42, "host": "robot", "started_unix_ms": 1000}},
                {"zid": "dddd", "metadata": {"name": "strawberry"}}]"#,
        )
        .unwrap();
        let rows = link_rows(&routers, &clients, 3_726_000);
        assert_eq!(rows.len(), 2);
        // Sorted by name: the one that did not say comes first.
        assert_eq!(rows[0].zid, "cccccccc");
        assert_eq!(rows[0].name, None);
        assert_eq!(rows[0].links, ["tls/10.0.0.2:41000"]);
        assert_eq!(rows[1].name.as_deref(), Some("hexapod-servo"));
        assert_eq!(rows[1].pid, Some(42));
        assert_eq!(rows[1].since_s, Some(3725.0));
        assert_eq!(rows[1].hub, "aaaaaaaa (robot)");
        let table = render_links(&rows);
        assert!(table.contains("hexapod-servo"), "{table}");
        assert!(table.contains("1h02m"), "{table}");
        assert!(table.contains("tcp/127.0.0.1:50000"), "{table}");
        assert!(render_links(&[]).contains("no sessions"));
    }

    const S: u64 = 1_000_000_000;
    const JSON: &str = "application/json;hexapod.RobotState";

    fn message(seq: u64, padding: usize) -> Vec<u8> {
        format!(
            "{{\"timestamp\":{{\"sec\":1,\"nsec\":0}},\"seq\":{seq},\"pad\":\"{}\"}}",
            "x".repeat(padding)
        )
        .into_bytes()
    }

    #[test]
    fn the_sequence_number_is_read_from_either_envelope() {
        let nested = br#"{"header":{"timestamp":{"sec":1,"nsec":0},"seq":9,"frame_id":"body"},"seq_like":3}"#;
        assert_eq!(sequence_number(nested), Some(9));
        let root = br#"{"timestamp":{"sec":1,"nsec":0},"seq":7,"frame_id":"ground","data":"AAAA"}"#;
        assert_eq!(sequence_number(root), Some(7));
        assert_eq!(sequence_number(br#"{"header":{"frame_id":"x"}}"#), None);
        assert_eq!(sequence_number(b"not json"), None);
    }

    #[test]
    fn a_protobuf_samples_sequence_is_the_one_beside_it_and_its_encoding_is_shown() {
        let mut m = Monitor::new(1.0);
        let key = "hexapod/r1/perception/elevation_map";
        let grid = "application/protobuf;foxglove.Grid";
        // Protobuf bytes that happen to be JSON-like are never parsed as JSON.
        let payload = message(99, 0);
        for (k, seq) in [1u64, 2, 4].into_iter().enumerate() {
            m.sample(key, grid, &payload, Some(seq), k as u64 * S / 10);
        }
        m.sample("hexapod/r1/other", grid, &payload, None, 0);
        let rows = m.rows(S / 2);
        let map = rows.iter().find(|r| r.key == key).unwrap();
        assert_eq!((map.last_seq, map.gaps), (Some(4), 1));
        assert_eq!(map.encoding, grid);
        let other = rows.iter().find(|r| r.key == "hexapod/r1/other").unwrap();
        assert_eq!(other.last_seq, None);
        let text = render(&rows, &[]);
        assert!(
            text.lines()
                .any(|l| l.starts_with(key) && l.ends_with(grid)),
            "{text}"
        );
    }

    #[test]
    fn rate_bandwidth_age_and_gaps_over_the_window() {
        let mut m = Monitor::new(2.0);
        let key = "hexapod/r1/servo/state";
        // 10 Hz for 3 s, samples of 100 bytes, numbered 1 to 34 without 5, 7, 10 and 11.
        let seqs: Vec<u64> = (1..=34).filter(|s| ![5, 7, 10, 11].contains(s)).collect();
        assert_eq!(seqs.len(), 30);
        for (k, seq) in seqs.into_iter().enumerate() {
            let payload = message(seq, 0);
            let padded = message(seq, 100 - payload.len());
            assert_eq!(padded.len(), 100);
            m.sample(key, JSON, &padded, None, 10 * S + k as u64 * S / 10);
        }
        let now = 10 * S + 29 * S / 10 + S / 2;
        let rows = m.rows(now);
        assert_eq!(rows.len(), 1);
        let r = &rows[0];
        // Samples at 10.0, 10.1 .. 12.9 s; at 13.4 s the last 2 s hold those from 11.4 s on:
        // 16 of them, so 8 Hz and 800 B/s.
        assert!((r.rate_hz - 8.0).abs() < 1e-9, "{}", r.rate_hz);
        assert!((r.bandwidth_bytes_s - 800.0).abs() < 1e-9);
        assert!((r.age_s - 0.5).abs() < 1e-9);
        assert_eq!(r.samples, 30);
        // Four numbers skipped.
        assert_eq!(r.last_seq, Some(34));
        assert_eq!(r.gaps, 4);
        // No liveliness token yet: the servo is not there.
        assert_eq!(r.alive, Some(false));
    }

    #[test]
    fn a_restarted_publisher_is_not_a_gap_and_liveliness_follows_the_tokens() {
        let mut m = Monitor::new(1.0);
        let key = "hexapod/r1/sensors/imu";
        for (k, seq) in [100u64, 101, 1, 2].into_iter().enumerate() {
            m.sample(key, JSON, &message(seq, 0), None, k as u64 * S / 100);
        }
        m.liveliness("hexapod/r1/alive/sim", true);
        // Binary payloads (virtual CAN frames) have no sequence number and no single publisher.
        m.sample("hexapod/r1/can/vcan0", "zenoh/bytes", &[0u8; 12], None, 0);
        let rows = m.rows(S / 10);
        let imu = rows.iter().find(|r| r.key == key).unwrap();
        assert_eq!(imu.gaps, 0);
        assert_eq!(imu.last_seq, Some(2));
        assert_eq!(imu.alive, Some(true));
        let can = rows.iter().find(|r| r.key.ends_with("vcan0")).unwrap();
        assert_eq!((can.alive, can.last_seq), (None, None));
        m.liveliness("hexapod/r1/alive/sim", false);
        let rows = m.rows(S / 10);
        assert_eq!(
            rows.iter().find(|r| r.key == key).unwrap().alive,
            Some(false)
        );
        let text = render(&rows, &m.tokens().collect::<Vec<_>>());
        assert!(
            text.lines().any(|l| l.starts_with(key) && l.contains("NO")),
            "{text}"
        );
    }
}
