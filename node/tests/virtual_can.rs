//! The virtual CAN bus between two Zenoh sessions: broadcast to every other endpoint, in order,
//! never to the sender; it says it is virtual.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use hexapod_bridge::transport::{CanTransport, TransportKind};
use hexapod_bridge::CanFrame;
use hexapod_model::keys::Keys;
use hexapod_node::hub::HubArgs;
use hexapod_node::virtual_can::VirtualCanTransport;
use hexapod_node::SessionArgs;

fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_cross_between_processes_like_a_broadcast_bus() {
    let hub = HubArgs::loopback().open(&config_dir()).await.unwrap();
    let endpoint = hub.endpoint().to_string();
    let a = hub.session;
    let b = SessionArgs::connecting_to(&endpoint)
        .open(&config_dir())
        .await
        .unwrap();
    let keys = Keys::new(&format!("vc{}", std::process::id())).unwrap();
    let (ka, kb) = (keys.clone(), keys.clone());
    // The transports are blocking, as the control thread uses them: run them off the runtime.
    tokio::task::spawn_blocking(move || {
        let mut master = VirtualCanTransport::open(&a, &ka, "vcan0").unwrap();
        let mut drive = VirtualCanTransport::open(&b, &kb, "vcan0").unwrap();
        let mut other_bus = VirtualCanTransport::open(&b, &kb, "vcan1").unwrap();
        assert_eq!(master.kind(), TransportKind::Virtual);
        assert_eq!(master.interface(), "vcan0");
        // Wait until the sessions see each other: SYNCs until one arrives.
        let sync = CanFrame::new(0x080, &[]).unwrap();
        let started = Instant::now();
        loop {
            assert!(
                started.elapsed() < Duration::from_secs(10),
                "no frame in 10 s"
            );
            master.send(&sync).unwrap();
            if drive.recv(Duration::from_millis(50)).unwrap().is_some() {
                break;
            }
        }
        while drive.recv(Duration::from_millis(50)).unwrap().is_some() {}
        while master.recv(Duration::from_millis(10)).unwrap().is_some() {}
        // Frames sent one by one and in bursts keep their order; the sender hears nothing of
        // its own; another bus nothing.
        let frames: Vec<CanFrame> = (0..100u8)
            .map(|k| CanFrame::new(0x181, &[k, 0, 0, 0, 0, 0]).unwrap())
            .collect();
        for f in &frames[..40] {
            master.send(f).unwrap();
        }
        master.send_burst(&frames[40..43]).unwrap();
        master.send_burst(&[]).unwrap();
        master.send_burst(&frames[43..]).unwrap();
        for f in &frames {
            let got = drive
                .recv(Duration::from_secs(2))
                .unwrap()
                .expect("every frame");
            assert_eq!(got.frame, *f);
        }
        assert!(master.recv(Duration::from_millis(100)).unwrap().is_none());
        assert!(other_bus
            .recv(Duration::from_millis(100))
            .unwrap()
            .is_none());
        // And back.
        let reply = CanFrame::new(0x581, &[0x60, 0x40, 0x60, 0, 0, 0, 0, 0]).unwrap();
        drive.send(&reply).unwrap();
        assert_eq!(
            master
                .recv(Duration::from_secs(2))
                .unwrap()
                .map(|r| r.frame),
            Some(reply)
        );
    })
    .await
    .unwrap();
}
