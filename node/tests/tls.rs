//! Mutual TLS through the hub, with the certificates `hexapod certs init` makes: a client the
//! robot's authority vouches for gets a session and its samples cross the hub; a client with no
//! certificate, or one of another robot's authority, gets none.

use std::path::{Path, PathBuf};
use std::time::Duration;

use hexapod_node::hub::HubArgs;
use hexapod_node::SessionArgs;

fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
}

fn certs(robot: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hexapod-tls-{robot}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    hexapod_node::certs::issue(robot, &["127.0.0.1".into()], 2)
        .unwrap()
        .write(&dir)
        .unwrap();
    dir
}

/// A client of `endpoint` as `identity` of `certs` (none: plain TLS without a certificate),
/// waiting at most 3 s for its session.
async fn client(
    endpoint: &str,
    certs: Option<&Path>,
    identity: &str,
) -> Result<zenoh::Session, String> {
    let args = SessionArgs {
        certs: certs.map(Path::to_owned),
        ..SessionArgs::connecting_to(endpoint)
    };
    let mut config = args
        .zenoh_config_as(&config_dir(), identity)
        .map_err(|e| e.to_string())?;
    config.insert_json5("connect/timeout_ms", "3000").unwrap();
    if certs.is_none() {
        // TLS toward the hub's authority, but nothing of its own to present.
        let ca = certs_of_hub().join("ca.pem");
        config
            .insert_json5(
                "transport/link/tls",
                &serde_json::json!({"root_ca_certificate": ca.display().to_string()}).to_string(),
            )
            .unwrap();
    }
    zenoh::open(config).await.map_err(|e| e.to_string())
}

fn certs_of_hub() -> PathBuf {
    std::env::temp_dir().join(format!("hexapod-tls-r1-{}", std::process::id()))
}

/// The hub of robot r1 on a free TLS port of loopback, with the certificates of `dir`.
async fn secure_hub(dir: &Path) -> hexapod_node::hub::Hub {
    HubArgs {
        listen: vec!["tls/127.0.0.1:0".into()],
        certs: Some(dir.to_owned()),
        robot_id: Some("r1".into()),
        ..HubArgs::default()
    }
    .open(&config_dir())
    .await
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_clients_of_the_robots_authority_get_a_session() {
    let ours = certs("r1");
    let theirs = certs("r2");
    let hub = secure_hub(&ours).await;
    let endpoint = hub.endpoint().to_string();
    assert!(endpoint.starts_with("tls/127.0.0.1:"), "{endpoint}");

    // The servo and the operator, each with its own certificate, meet through the hub.
    let servo = client(&endpoint, Some(&ours), "servo").await.unwrap();
    let operator = client(&endpoint, Some(&ours), "operator").await.unwrap();
    let subscriber = servo
        .declare_subscriber("hexapod/r1/operator/stop")
        .await
        .unwrap();
    let mut received = None;
    for _ in 0..50 {
        operator
            .put("hexapod/r1/operator/stop", "{}")
            .await
            .unwrap();
        if let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(100), subscriber.recv_async()).await
        {
            received = Some(sample);
            break;
        }
    }
    assert!(received.is_some(), "nothing crossed the hub under TLS");
    // The hub sees them over TLS.
    let routers = hexapod_node::hub::routers(&hub.session).await.unwrap();
    let links: Vec<&str> = routers[0]
        .sessions
        .iter()
        .flat_map(|s| s.links.iter().map(|l| l.dst.as_str()))
        .collect();
    assert!(
        links.len() >= 2 && links.iter().all(|l| l.starts_with("tls/")),
        "{links:?}"
    );

    // No certificate, or another robot's: no session.
    let anonymous = client(&endpoint, None, "operator").await;
    assert!(
        anonymous.is_err(),
        "a client without a certificate got a session"
    );
    let stranger = client(&endpoint, Some(&theirs), "servo").await;
    assert!(stranger.is_err(), "another robot's servo got a session");
    // A missing certificate file is named before Zenoh is asked.
    let missing = SessionArgs {
        certs: Some(ours.clone()),
        identity: Some("nobody".into()),
        ..SessionArgs::connecting_to(&endpoint)
    }
    .zenoh_config(&config_dir())
    .unwrap_err()
    .to_string();
    assert!(missing.contains("nobody.pem"), "{missing}");
    for dir in [ours, theirs] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

/// Samples `subscriber` receives within `window`.
async fn count_within(
    subscriber: &zenoh::pubsub::Subscriber<
        zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>,
    >,
    window: Duration,
) -> usize {
    let mut count = 0;
    let deadline = tokio::time::Instant::now() + window;
    while let Ok(Ok(_)) = tokio::time::timeout_at(deadline, subscriber.recv_async()).await {
        count += 1;
    }
    count
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_hub_lets_each_identity_put_on_its_own_keys_only() {
    // Another authority's name (and directory): the access control is the hub's, for r1.
    let dir = certs("r1-acl");
    let hub = secure_hub(&dir).await;
    let endpoint = hub.endpoint().to_string();
    let open = |identity: &'static str| {
        let endpoint = endpoint.clone();
        let dir = dir.clone();
        async move {
            let args = SessionArgs {
                certs: Some(dir),
                ..SessionArgs::connecting_to(&endpoint)
            };
            args.open_as(&config_dir(), identity).await.unwrap()
        }
    };
    let servo = open("servo").await;
    let planner = open("planner").await;
    let operator = open("operator").await;
    let plans = servo
        .declare_subscriber("hexapod/r1/planner/step_plan")
        .await
        .unwrap();
    let stops = servo
        .declare_subscriber("hexapod/r1/operator/stop")
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;

    // The operator's forged plans and its own robot's other keys: dropped at the hub.
    for _ in 0..20 {
        operator
            .put("hexapod/r1/planner/step_plan", "forged")
            .await
            .unwrap();
        operator
            .put("hexapod/r1/servo/status", "forged")
            .await
            .unwrap();
    }
    let servo_status = planner
        .declare_subscriber("hexapod/r1/servo/status")
        .await
        .unwrap();
    assert_eq!(count_within(&plans, Duration::from_millis(500)).await, 0);
    // The planner's plans and the operator's stops arrive, every one.
    for _ in 0..20 {
        planner
            .put("hexapod/r1/planner/step_plan", "plan")
            .await
            .unwrap();
        operator
            .put("hexapod/r1/operator/stop", "{}")
            .await
            .unwrap();
        operator
            .put("hexapod/r1/servo/status", "forged")
            .await
            .unwrap();
    }
    assert_eq!(count_within(&plans, Duration::from_millis(500)).await, 20);
    assert_eq!(count_within(&stops, Duration::from_millis(100)).await, 20);
    assert_eq!(
        count_within(&servo_status, Duration::from_millis(100)).await,
        0
    );

    // The planner answers queries on its status; the operator may ask.
    let _status = planner
        .declare_queryable("hexapod/r1/planner/status")
        .callback(|query| {
            let key = query.key_expr().clone();
            tokio::spawn(async move { query.reply(key, "status").await.unwrap() });
        })
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    let replies = operator
        .get("hexapod/r1/planner/status")
        .timeout(Duration::from_secs(2))
        .await
        .unwrap();
    let mut answered = 0;
    while let Ok(reply) = replies.recv_async().await {
        answered += usize::from(reply.into_result().is_ok());
    }
    assert_eq!(answered, 1, "the planner's status did not cross the hub");

    // Each holds only its own liveliness token (seen from another session: a session sees its
    // own tokens without the hub).
    let tokens = planner
        .liveliness()
        .declare_subscriber("hexapod/r1/alive/*")
        .history(true)
        .await
        .unwrap();
    let _real = servo
        .liveliness()
        .declare_token("hexapod/r1/alive/servo")
        .await
        .unwrap();
    let _fake = operator
        .liveliness()
        .declare_token("hexapod/r1/alive/perception")
        .await
        .unwrap();
    // Until the real one shows (a loaded machine is slow), then a while longer for the fake.
    let mut seen = Vec::new();
    let mut deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    while let Ok(Ok(sample)) = tokio::time::timeout_at(deadline, tokens.recv_async()).await {
        seen.push(sample.key_expr().to_string());
        if seen.len() == 1 {
            deadline = tokio::time::Instant::now() + Duration::from_millis(800);
        }
    }
    assert_eq!(seen, ["hexapod/r1/alive/servo"]);

    // The operator's tools read the hub's admin space (`hexapod monitor --links`).
    let routers = hexapod_node::hub::routers(&operator).await.unwrap();
    assert_eq!(routers.len(), 1);
    assert!(routers[0].sessions.len() >= 3, "{:?}", routers[0].sessions);
    let _ = std::fs::remove_dir_all(dir);
}
