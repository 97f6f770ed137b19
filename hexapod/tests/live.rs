//! `hexapod echo` and `hexapod monitor` as separate processes, watching messages this test
//! publishes over Zenoh: echo prints them decoded, monitor counts their rate, last sequence
//! number and gaps, and follows the publisher's liveliness token.

use hexapod_model::messages::{Header, Imu, Message, Time, BODY_FRAME};
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use hexapod_model::keys::{Keys, Process, Topic};
use hexapod_model::YawPitchRoll;
use hexapod_node::hub::HubArgs;

fn config_dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../config"))
}

struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn tool(args: &[&str]) -> Killed {
    let child = Command::new(env!("CARGO_BIN_EXE_hexapod"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("hexapod starts");
    Killed(child)
}

fn imu(seq: u64) -> Imu {
    Imu {
        header: Header::new(
            Time::from_nanos(1_000_000_000 + seq * 50_000_000),
            seq,
            BODY_FRAME,
        ),
        orientation: YawPitchRoll::new(0.01 * seq as f64, 0.0, 0.0),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn echo_prints_what_is_published_and_monitor_counts_rate_gaps_and_liveliness() {
    let keys = Keys::new(&format!("live{}", std::process::id())).unwrap();
    let key = keys.topic(Topic::Imu);
    let hub = HubArgs::loopback().open(&config_dir()).await.unwrap();
    let endpoint = hub.endpoint().to_string();
    let session = hub.session;
    let config = config_dir().display().to_string();
    let watched = keys.all();
    let mut echo = tool(&[
        "echo",
        &key,
        "--count",
        "5",
        "--config-dir",
        &config,
        "--connect",
        &endpoint,
    ]);
    let mut monitor = tool(&[
        "monitor",
        &watched,
        "--interval",
        "0.5",
        "--window",
        "2",
        "--duration",
        "60",
        "--config-dir",
        &config,
        "--connect",
        &endpoint,
    ]);
    // Both tools connected, and their subscriptions given time to reach this session.
    let connected = Instant::now();
    let clients = || async {
        let routers = hexapod_node::hub::routers(&session).await.unwrap();
        routers
            .iter()
            .flat_map(|r| &r.sessions)
            .filter(|s| s.whatami == "client")
            .count()
    };
    while clients().await < 2 {
        assert!(
            connected.elapsed() < Duration::from_secs(30),
            "the tools did not connect"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;

    // The sim's token, then 20 Hz for 3 s, numbered 1 to 61 without 30.
    let token = session
        .liveliness()
        .declare_token(keys.alive(Process::Sim))
        .await
        .unwrap();
    let publisher = hexapod_node::MessagePublisher::<Imu>::declare(&session, key.clone())
        .await
        .unwrap();
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    for seq in (1..=61).filter(|s| *s != 30) {
        tick.tick().await;
        publisher.put(&imu(seq)).await.unwrap();
    }
    tokio::time::sleep(Duration::from_millis(1200)).await;
    token.undeclare().await.unwrap();
    tokio::time::sleep(Duration::from_millis(1200)).await;

    // Echo: the first five messages, decoded to what was sent.
    let lines: Vec<String> = BufReader::new(echo.0.stdout.take().unwrap())
        .lines()
        .map(Result::unwrap)
        .collect();
    assert_eq!(echo.0.wait().unwrap().code(), Some(0));
    assert_eq!(lines.len(), 5, "{lines:?}");
    let first_seq = {
        let line: serde_json::Value = serde_json::from_str(&lines[0]).unwrap();
        line["message"]["header"]["seq"].as_u64().unwrap()
    };
    for (k, line) in lines.iter().enumerate() {
        let line: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(line["key"], key.as_str());
        assert_eq!(line["schema"], Imu::SCHEMA);
        let message: Imu = serde_json::from_value(line["message"].clone()).unwrap();
        assert_eq!(message, imu(first_seq + k as u64));
    }

    // Monitor: stopped by SIGTERM; every table it printed, by key.
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(monitor.0.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .unwrap();
    let text = {
        let mut out = String::new();
        std::io::Read::read_to_string(&mut monitor.0.stdout.take().unwrap(), &mut out).unwrap();
        out
    };
    assert_eq!(monitor.0.wait().unwrap().code(), Some(0), "{text}");
    let rows: Vec<Vec<&str>> = text
        .lines()
        .filter(|l| l.starts_with(&key))
        .map(|l| l.split_whitespace().collect())
        .collect();
    assert!(rows.len() >= 4, "{text}");
    // Columns: key, alive, rate ("20.0Hz"), bandwidth (value unit), last seq, age, gaps.
    let rate = |r: &Vec<&str>| r[2].trim_end_matches("Hz").parse::<f64>().unwrap();
    let peak = rows.iter().map(rate).fold(0.0, f64::max);
    assert!(
        (15.0..=25.0).contains(&peak),
        "peak rate {peak} Hz:\n{text}"
    );
    assert!(rows.iter().any(|r| r[1] == "yes"), "{text}");
    let last = rows.last().unwrap();
    assert_eq!(last[1], "NO", "the token was undeclared:\n{text}");
    assert_eq!(last[5], "61", "{text}");
    assert_eq!(last[7], "1", "one number skipped:\n{text}");
    session.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn monitor_links_lists_the_hubs_sessions_with_who_they_are() {
    let hub = HubArgs::loopback().open(&config_dir()).await.unwrap();
    let endpoint = hub.endpoint().to_string();
    let config = config_dir().display().to_string();
    // A client that stays connected: an echo with nothing to print.
    let echo = tool(&[
        "echo",
        "hexapod/links/**",
        "--config-dir",
        &config,
        "--connect",
        &endpoint,
    ]);
    let connected = Instant::now();
    while hexapod_node::hub::routers(&hub.session).await.unwrap()[0]
        .sessions
        .is_empty()
    {
        assert!(
            connected.elapsed() < Duration::from_secs(30),
            "echo never connected"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let mut monitor = tool(&[
        "monitor",
        "--links",
        "--interval",
        "1",
        "--duration",
        "2.5",
        "--config-dir",
        &config,
        "--connect",
        &endpoint,
    ]);
    let text = tokio::task::spawn_blocking(move || {
        let mut out = String::new();
        std::io::Read::read_to_string(&mut monitor.0.stdout.take().unwrap(), &mut out).unwrap();
        assert_eq!(monitor.0.wait().unwrap().code(), Some(0));
        out
    })
    .await
    .unwrap();
    // The last table: both tools, by program and process id, as clients over TCP.
    let table = text.rsplit("hub ").next().unwrap();
    let echo_row = table
        .lines()
        .find(|l| l.contains("hexapod echo"))
        .unwrap_or_else(|| panic!("no echo row:\n{text}"));
    assert!(echo_row.contains("client"), "{echo_row}");
    assert!(echo_row.contains(&echo.0.id().to_string()), "{echo_row}");
    assert!(echo_row.contains("tcp/127.0.0.1:"), "{echo_row}");
    assert!(table.contains("hexapod monitor"), "{text}");
}
