//! The shipped zenoh.json5 works, and messages cross a real Zenoh session with their schema.

use hexapod_model::messages::{Header, Imu, Message, MessageError, Time, BODY_FRAME};
use std::path::{Path, PathBuf};
use std::time::Duration;

use hexapod_model::keys::{Keys, Topic};
use hexapod_model::YawPitchRoll;
use hexapod_node::hub::HubArgs;
use hexapod_node::{decode_sample, MessagePublisher, SessionArgs};

fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
}

/// A hub on a free port and two clients of it: what passes between them passes the hub.
async fn hub_and_two_clients() -> (hexapod_node::hub::Hub, zenoh::Session, zenoh::Session) {
    let hub = HubArgs::loopback().open(&config_dir()).await.unwrap();
    let client = || async {
        SessionArgs::connecting_to(hub.endpoint())
            .open(&config_dir())
            .await
            .unwrap()
    };
    let (a, b) = (client().await, client().await);
    (hub, a, b)
}

/// Publish `message` until `subscriber` receives a sample: peers need a moment to connect and
/// propagate the subscription.
async fn first_sample_of<T: Message>(
    publisher: &MessagePublisher<T>,
    message: &T,
    subscriber: &zenoh::pubsub::Subscriber<
        zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>,
    >,
) -> zenoh::sample::Sample {
    for _ in 0..50 {
        publisher.put(message).await.unwrap();
        if let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(100), subscriber.recv_async()).await
        {
            return sample;
        }
    }
    panic!("no sample within 5 s");
}

#[test]
fn the_shipped_zenoh_config_is_a_client_of_the_hub_and_overrides_apply() {
    let config = SessionArgs::default().zenoh_config(&config_dir()).unwrap();
    assert_eq!(config.get_json("mode").unwrap(), "\"client\"");
    assert_eq!(
        config.get_json("connect/endpoints").unwrap(),
        "[\"tcp/127.0.0.1:7447\"]"
    );
    let config = SessionArgs::connecting_to("tcp/127.0.0.1:7999")
        .zenoh_config(&config_dir())
        .unwrap();
    let text = config.get_json("connect/endpoints").unwrap();
    assert_eq!(text, "[\"tcp/127.0.0.1:7999\"]");
    let missing = SessionArgs {
        zenoh_config: Some("/nonexistent/zenoh.json5".into()),
        ..SessionArgs::default()
    };
    assert!(missing
        .zenoh_config(&config_dir())
        .unwrap_err()
        .to_string()
        .contains("/nonexistent"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_protobuf_map_crosses_with_its_seq_beside_it_and_its_json_view_is_refused() {
    use hexapod_model::messages::{encode_json, ElevationMap, Grid, GROUND_FRAME};
    let (_hub, a, b) = hub_and_two_clients().await;
    let key = Keys::new("t1").unwrap().topic(Topic::ElevationMap);
    let subscriber = b.declare_subscriber(&key).await.unwrap();
    let publisher = MessagePublisher::<ElevationMap>::declare(&a, key.clone())
        .await
        .unwrap();
    let map = ElevationMap(Grid::pack(
        Header::new(Time::from_nanos(2_000_000_001), 41, GROUND_FRAME),
        (-1.0, -1.0),
        0.025,
        2,
        ["height", "variance"],
        [[0.1f32, 1e-4], [f32::NAN, f32::NAN]],
    ));
    let sample = first_sample_of(&publisher, &map, &subscriber).await;
    assert_eq!(
        sample.encoding().to_string(),
        "application/protobuf;foxglove.Grid"
    );
    assert_eq!(hexapod_node::seq_of(&sample), Some(41));
    let back: ElevationMap = decode_sample(&sample).unwrap();
    assert_eq!(
        back.0.header, map.0.header,
        "the seq came back from beside the payload"
    );
    assert_eq!(encode_json(&back), encode_json(&map));
    // The same map's JSON view under the JSON encoding is not what the key carries.
    let mut raw = None;
    for _ in 0..50 {
        a.put(&key, encode_json(&map))
            .encoding(zenoh::bytes::Encoding::APPLICATION_JSON.with_schema("foxglove.Grid"))
            .await
            .unwrap();
        if let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(100), subscriber.recv_async()).await
        {
            if sample
                .encoding()
                .to_string()
                .starts_with("application/json")
            {
                raw = Some(sample);
                break;
            }
        }
    }
    let raw = raw.expect("no JSON sample within 5 s");
    assert!(matches!(
        decode_sample::<ElevationMap>(&raw),
        Err(MessageError::UnknownSchema { .. })
    ));
    a.close().await.unwrap();
    b.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_message_crosses_loopback_with_its_schema_and_bad_ones_are_refused() {
    let (_hub, a, b) = hub_and_two_clients().await;
    let keys = Keys::new("t1").unwrap();
    let key = keys.topic(Topic::Imu);
    let subscriber = b.declare_subscriber(&key).await.unwrap();
    let publisher = MessagePublisher::<Imu>::declare(&a, key.clone())
        .await
        .unwrap();
    let imu = Imu {
        header: Header::new(Time::from_nanos(123), 5, BODY_FRAME),
        orientation: YawPitchRoll::new(0.1, -0.02, 0.03),
    };
    let sample = first_sample_of(&publisher, &imu, &subscriber).await;
    assert_eq!(
        sample.encoding().to_string(),
        "application/json;hexapod.Imu"
    );
    let back: Imu = decode_sample(&sample).unwrap();
    assert_eq!(back, imu);
    // Under another type's schema, or as plain bytes, the same payload is refused.
    assert!(matches!(
        decode_sample::<hexapod_model::messages::RobotState>(&sample),
        Err(MessageError::UnknownSchema { .. })
    ));
    // Puts are best-effort (congestion control drops under load): retry, and skip any Imu
    // samples still queued from the loop above.
    let mut raw = None;
    for _ in 0..50 {
        a.put(&key, "{}").await.unwrap();
        if let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(100), subscriber.recv_async()).await
        {
            if sample.payload().to_bytes().as_ref() == b"{}" {
                raw = Some(sample);
                break;
            }
        }
    }
    let raw = raw.expect("no raw sample within 5 s");
    assert!(decode_sample::<Imu>(&raw).is_err());
    assert_eq!(Imu::SCHEMA, "hexapod.Imu");
    a.close().await.unwrap();
    b.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn liveliness_tokens_appear_and_vanish() {
    use hexapod_model::keys::Process;
    use zenoh::sample::SampleKind;
    let (_hub, a, b) = hub_and_two_clients().await;
    let keys = Keys::new("t2").unwrap();
    let watcher = b
        .liveliness()
        .declare_subscriber(keys.alive_any())
        .history(true)
        .await
        .unwrap();
    let token = hexapod_node::declare_alive(&a, &keys, Process::Planner)
        .await
        .unwrap();
    let put = tokio::time::timeout(Duration::from_secs(5), watcher.recv_async())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(put.kind(), SampleKind::Put);
    assert_eq!(put.key_expr().as_str(), "hexapod/t2/alive/planner");
    token.undeclare().await.unwrap();
    let gone = tokio::time::timeout(Duration::from_secs(5), watcher.recv_async())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(gone.kind(), SampleKind::Delete);
    a.close().await.unwrap();
    b.close().await.unwrap();
}
