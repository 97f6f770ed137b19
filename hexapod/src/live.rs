//! The Zenoh side of `hexapod monitor` (a live table of key expressions) and `hexapod echo`
//! (decoded messages as JSON lines).

use std::io::{IsTerminal, Write};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{bail, Result};
use clap::Args;
use hexapod_model::messages;
use hexapod_node::clock::wall_now_ns;
use hexapod_node::SessionArgs;
use serde_json::json;
use zenoh::sample::SampleKind;

use crate::monitor::{link_rows, render, render_links, Monitor};

#[derive(Debug, Args)]
pub struct MonitorArgs {
    /// Key expression to watch.
    #[arg(default_value = "hexapod/**")]
    pub key: String,
    /// Seconds between table updates.
    #[arg(long, default_value_t = 1.0)]
    pub interval: f64,
    /// Seconds over which rates and bandwidths are measured.
    #[arg(long, default_value_t = 2.0)]
    pub window: f64,
    /// Stop after this many seconds [default: until SIGINT or SIGTERM].
    #[arg(long)]
    pub duration: Option<f64>,
    /// Show the hub's sessions and links instead (from Zenoh's admin space): who is
    /// connected, over which protocol and address, since when.
    #[arg(long)]
    pub links: bool,
    #[command(flatten)]
    pub session: SessionArgs,
}

#[derive(Debug, Args)]
pub struct EchoArgs {
    /// Key expression to print.
    pub key: String,
    /// Stop after this many messages.
    #[arg(long)]
    pub count: Option<u64>,
    /// Stop after this many seconds [default: until SIGINT or SIGTERM, or --count].
    #[arg(long)]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub session: SessionArgs,
}

fn positive(name: &str, value: f64) -> Result<()> {
    if !(value.is_finite() && value > 0.0) {
        bail!("--{name} must be a positive number of seconds, not {value}");
    }
    Ok(())
}

/// Resolves on SIGINT, SIGTERM, or after `duration_s` when given.
pub(crate) async fn until_stopped(duration_s: Option<f64>) {
    let mut terminate =
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(t) => t,
            Err(_) => return,
        };
    let timeout = async {
        match duration_s {
            Some(s) => tokio::time::sleep(Duration::from_secs_f64(s)).await,
            None => std::future::pending().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = terminate.recv() => {}
        _ = timeout => {}
    }
}

/// One received sample as a JSON line: the key, the receipt time, and the message decoded and
/// validated by the schema its encoding names; a virtual CAN frame as its id and data; anything
/// else as its encoding and size with why it did not decode.
pub fn echo_line(
    key: &str,
    encoding: &str,
    payload: &[u8],
    seq: Option<u64>,
    received_ns: u64,
) -> String {
    let schema = encoding.split_once(';').map(|(_, s)| s);
    let line = match schema.map(|_| messages::decode_encoded(encoding, payload, seq)) {
        Some(Ok(message)) => json!({
            "key": key,
            "received_ns": received_ns,
            "schema": schema,
            "message": message,
        }),
        Some(Err(e)) => json!({
            "key": key,
            "received_ns": received_ns,
            "encoding": encoding,
            "bytes": payload.len(),
            "error": e.to_string(),
        }),
        None => match hexapod_node::virtual_can::burst::decode(payload) {
            // One sender's frames of a cycle, by bus.
            Some(burst) if key.contains("/can/") => json!({
                "key": key,
                "received_ns": received_ns,
                "can": burst.buses.iter().map(|bus| (
                    bus.interface.to_string(),
                    bus.frames.iter().map(|frame| json!({
                        "id": format!("0x{:03X}", frame.id()),
                        "data": frame.data().iter().map(|b| format!("{b:02X}")).collect::<String>(),
                    })).collect::<serde_json::Value>(),
                )).collect::<serde_json::Map<String, serde_json::Value>>(),
            }),
            _ => json!({
                "key": key,
                "received_ns": received_ns,
                "encoding": encoding,
                "bytes": payload.len(),
                "error": "no schema in the encoding",
            }),
        },
    };
    line.to_string()
}

/// `hexapod echo`.
pub fn echo(config_dir: &Path, args: &EchoArgs) -> Result<()> {
    if let Some(d) = args.duration {
        positive("duration", d)?;
    }
    crate::runtime()?.block_on(async {
        let session = args.session.open(config_dir).await?;
        let subscriber = session
            .declare_subscriber(args.key.as_str())
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {}: {e}", args.key))?;
        let mut printed = 0u64;
        let stop = until_stopped(args.duration);
        tokio::pin!(stop);
        let mut stdout = std::io::stdout().lock();
        while args.count.is_none_or(|n| printed < n) {
            tokio::select! {
                sample = subscriber.recv_async() => {
                    let Ok(sample) = sample else { break };
                    let line = echo_line(
                        sample.key_expr().as_str(),
                        &sample.encoding().to_string(),
                        &sample.payload().to_bytes(),
                        hexapod_node::seq_of(&sample),
                        wall_now_ns(),
                    );
                    // A closed pipe (`| head`) ends the echo.
                    if writeln!(stdout, "{line}").is_err() {
                        break;
                    }
                    printed += 1;
                }
                _ = &mut stop => break,
            }
        }
        let _ = stdout.flush();
        drop(subscriber);
        session.close().await.map_err(anyhow::Error::msg)?;
        Ok(())
    })
}

/// `hexapod monitor`.
pub fn monitor(config_dir: &Path, args: &MonitorArgs) -> Result<()> {
    positive("interval", args.interval)?;
    positive("window", args.window)?;
    if let Some(d) = args.duration {
        positive("duration", d)?;
    }
    crate::runtime()?.block_on(async {
        let session = args.session.open(config_dir).await?;
        if args.links {
            return monitor_links(&session, args).await;
        }
        // Samples are counted on Zenoh's thread, reading only the header off the payload in
        // place (clouds and maps are megabytes a second): no copy, no queue.
        let monitor = Arc::new(Mutex::new(Monitor::new(args.window)));
        let counted = monitor.clone();
        let _samples = session
            .declare_subscriber(args.key.as_str())
            .callback(move |sample| {
                let payload = sample.payload().to_bytes();
                counted.lock().expect("monitor lock").sample(
                    sample.key_expr().as_str(),
                    &sample.encoding().to_string(),
                    &payload,
                    hexapod_node::seq_of(&sample),
                    wall_now_ns(),
                );
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {}: {e}", args.key))?;
        let tokens = monitor.clone();
        let _tokens = session
            .liveliness()
            .declare_subscriber("hexapod/*/alive/*")
            .history(true)
            .callback(move |sample| {
                tokens
                    .lock()
                    .expect("monitor lock")
                    .liveliness(sample.key_expr().as_str(), sample.kind() == SampleKind::Put);
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to liveliness: {e}"))?;
        let mut tick = tokio::time::interval(Duration::from_secs_f64(args.interval));
        let stop = until_stopped(args.duration);
        tokio::pin!(stop);
        let tty = std::io::stdout().is_terminal();
        loop {
            tokio::select! {
                _ = tick.tick() => {
                    let table = {
                        let mut m = monitor.lock().expect("monitor lock");
                        let rows = m.rows(wall_now_ns());
                        let tokens: Vec<&str> = m.tokens().collect();
                        render(&rows, &tokens)
                    };
                    if !show(&table, tty) {
                        break;
                    }
                }
                _ = &mut stop => break,
            }
        }
        session.close().await.map_err(anyhow::Error::msg)?;
        Ok(())
    })
}

/// Redraw `table` in place on a terminal, or write it on a line of its own; false when
/// stdout is gone.
fn show(table: &str, tty: bool) -> bool {
    let mut stdout = std::io::stdout().lock();
    let written = if tty {
        write!(stdout, "\x1b[H\x1b[2J{table}")
    } else {
        writeln!(stdout, "{table}")
    };
    written.and_then(|_| stdout.flush()).is_ok()
}

/// `hexapod monitor --links`.
async fn monitor_links(session: &zenoh::Session, args: &MonitorArgs) -> Result<()> {
    let mut tick = tokio::time::interval(Duration::from_secs_f64(args.interval));
    let stop = until_stopped(args.duration);
    tokio::pin!(stop);
    let tty = std::io::stdout().is_terminal();
    loop {
        tokio::select! {
            _ = tick.tick() => {
                let routers = hexapod_node::hub::routers(session).await?;
                let clients = hexapod_node::hub::clients(session).await?;
                let rows = link_rows(&routers, &clients, wall_now_ns() / 1_000_000);
                if !show(&render_links(&rows), tty) {
                    break;
                }
            }
            _ = &mut stop => break,
        }
    }
    session.close().await.map_err(anyhow::Error::msg)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use hexapod_model::messages::{Header, Imu, Message, Time, BODY_FRAME};
    use hexapod_model::YawPitchRoll;

    #[test]
    fn echo_decodes_by_the_schema_in_the_encoding() {
        let imu = Imu {
            header: Header::new(Time::from_nanos(5_000_000_123), 7, BODY_FRAME),
            orientation: YawPitchRoll::new(0.1, -0.2, 0.3),
        };
        let payload = serde_json::to_vec(&imu).unwrap();
        let encoding = format!("application/json;{}", Imu::SCHEMA);
        let line: serde_json::Value = serde_json::from_str(&echo_line(
            "hexapod/r1/sensors/imu",
            &encoding,
            &payload,
            None,
            42,
        ))
        .unwrap();
        assert_eq!(line["key"], "hexapod/r1/sensors/imu");
        assert_eq!(line["received_ns"], 42);
        assert_eq!(line["message"]["header"]["seq"], 7);
        assert_eq!(line["message"]["orientation"]["pitch_rad"], -0.2);
        // A message its schema refuses (here, not finite) is reported, not printed as valid.
        let bad = String::from_utf8(payload).unwrap().replace("0.3", "1e999");
        let line: serde_json::Value =
            serde_json::from_str(&echo_line("k", &encoding, bad.as_bytes(), None, 0)).unwrap();
        assert!(line.get("message").is_none());
        assert!(line["error"].as_str().is_some(), "{line}");
    }

    #[test]
    fn echo_prints_a_protobuf_map_as_its_json_view_and_refuses_json_under_its_name() {
        use hexapod_model::messages::{encode, encode_json, encoding, ElevationMap, Grid};
        let header = Header::new(Time::from_nanos(3_000_000_000), 0, "ground");
        let map = ElevationMap(Grid::pack(
            header,
            (0.5, -1.0),
            0.02,
            1,
            ["height", "variance"],
            [[0.25f32, 1e-4]],
        ));
        let key = "hexapod/r1/perception/elevation_map";
        let line: serde_json::Value = serde_json::from_str(&echo_line(
            key,
            &encoding::<ElevationMap>(),
            &encode(&map),
            Some(12),
            0,
        ))
        .unwrap();
        assert_eq!(line["schema"], "foxglove.Grid", "{line}");
        assert_eq!(
            line["message"]["seq"], 12,
            "the seq from beside the payload"
        );
        assert_eq!(line["message"]["column_count"], 1);
        assert_eq!(line["message"]["pose"]["position"]["x"], 0.5);
        // Four bytes of 0.25 and four of 1e-4, little-endian, base64.
        let data: Vec<u8> = [0.25f32, 1e-4]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        use base64::Engine;
        let expected = base64::engine::general_purpose::STANDARD.encode(data);
        assert_eq!(line["message"]["data"], expected.as_str());
        // The JSON view sent under the protobuf encoding's schema, with the JSON MIME type.
        let line: serde_json::Value = serde_json::from_str(&echo_line(
            key,
            "application/json;foxglove.Grid",
            &encode_json(&map),
            None,
            0,
        ))
        .unwrap();
        let error = line["error"].as_str().unwrap();
        assert!(error.contains("travels as application/protobuf"), "{error}");
    }

    #[test]
    fn echo_shows_a_virtual_can_burst_as_ids_and_data() {
        let payload = burst_payload();
        let line: serde_json::Value = serde_json::from_str(&echo_line(
            "hexapod/r1/can/frames",
            "zenoh/bytes",
            &payload,
            None,
            0,
        ))
        .unwrap();
        let vcan0 = &line["can"]["vcan0"];
        assert_eq!(vcan0[0]["id"], "0x201");
        assert_eq!(vcan0[0]["data"], "0F00");
        assert_eq!(vcan0[1]["id"], "0x080");
        assert_eq!(vcan0[1]["data"], "");
        assert!(vcan0.get(2).is_none());
        assert_eq!(line["can"]["vcan1"][0]["id"], "0x080");
        assert_eq!(line["can"].as_object().unwrap().len(), 2);
    }

    /// A burst as the virtual buses carry it (sender id, then each bus's name, frame count
    /// and frames, each its id, length and data): on vcan0 an RPDO to node 1 with controlword
    /// 0x000F, then a SYNC; on vcan1 a SYNC.
    fn burst_payload() -> Vec<u8> {
        let mut payload = 9u64.to_le_bytes().to_vec();
        payload.extend([5, b'v', b'c', b'a', b'n', b'0', 2, 0]);
        payload.extend([0x01, 0x02, 2, 0x0F, 0x00]);
        payload.extend([0x80, 0x00, 0]);
        payload.extend([5, b'v', b'c', b'a', b'n', b'1', 1, 0]);
        payload.extend([0x80, 0x00, 0]);
        payload
    }
}
