//! The virtual CAN bus between two Zenoh sessions: broadcast to every other endpoint, in order,
//! never to the sender; it says it is virtual.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use hexapod_bridge::transport::{CanBuses, CanTransport, TransportKind};
use hexapod_bridge::CanFrame;
use hexapod_model::keys::Keys;
use hexapod_node::hub::HubArgs;
use hexapod_node::virtual_can::{VirtualCanBuses, VirtualCanTransport};
use hexapod_node::SessionArgs;
use zenoh::Wait;

fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
}

/// A loopback hub's own session and a client's of it.
async fn two_sessions() -> (zenoh::Session, zenoh::Session) {
    let hub = HubArgs::loopback().open(&config_dir()).await.unwrap();
    let endpoint = hub.endpoint().to_string();
    let b = SessionArgs::connecting_to(&endpoint)
        .open(&config_dir())
        .await
        .unwrap();
    (hub.session, b)
}

/// `send` until `drive` hears something (the sessions' routes are up), for at most 10 s.
fn until_heard(drive: &mut VirtualCanTransport, mut send: impl FnMut()) {
    let started = Instant::now();
    loop {
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "no frame in 10 s"
        );
        send();
        if drive.recv(Duration::from_millis(50)).unwrap().is_some() {
            return;
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_cross_between_processes_like_a_broadcast_bus() {
    let (a, b) = two_sessions().await;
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
        until_heard(&mut drive, || master.send(&sync).unwrap());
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cycle_for_every_bus_is_one_message_and_each_drive_hears_its_own_bus() {
    let (a, b) = two_sessions().await;
    let keys = Keys::new(&format!("vb{}", std::process::id())).unwrap();
    // Every message on the buses' key, as a third party sees it.
    let watcher = b.declare_subscriber(keys.virtual_can()).await.unwrap();
    let (ka, kb) = (keys.clone(), keys.clone());
    let (a2, b2) = (a.clone(), b.clone());
    let interfaces: Vec<String> = (0..3).map(|k| format!("vcan{k}")).collect();
    let refused = tokio::task::spawn_blocking(move || {
        assert!(VirtualCanBuses::open(&a2, &ka, &["x".into(), "x".into()]).is_err());
        let mut master = VirtualCanBuses::open(&a2, &ka, &interfaces).unwrap();
        assert_eq!(master.kind(), TransportKind::Virtual);
        assert_eq!(master.interfaces(), interfaces.as_slice());
        let mut drives: Vec<VirtualCanTransport> = interfaces
            .iter()
            .map(|i| VirtualCanTransport::open(&b2, &kb, i).unwrap())
            .collect();
        let rpdo = |k: u8| CanFrame::new(0x201 + u32::from(k), &[k, 0]).unwrap();
        let sync = CanFrame::new(0x080, &[]).unwrap();
        // Until the sessions see each other.
        until_heard(&mut drives[0], || {
            assert!(master.send_bursts(&[vec![sync]]).is_empty())
        });
        std::thread::sleep(Duration::from_millis(100));
        for d in &mut drives {
            while d.recv(Duration::from_millis(20)).unwrap().is_some() {}
        }
        // One cycle: each bus its RPDO and SYNC, bus 1 nothing.
        let cycle = vec![vec![rpdo(0), sync], vec![], vec![rpdo(2), sync]];
        assert!(master.send_bursts(&cycle).is_empty());
        for (k, d) in drives.iter_mut().enumerate() {
            let got: Vec<CanFrame> =
                std::iter::from_fn(|| d.recv(Duration::from_millis(300)).unwrap().map(|r| r.frame))
                    .collect();
            assert_eq!(got, cycle[k], "vcan{k}");
        }
        // The drives answer, each on its bus; the master has them by bus, each bus in order.
        let answer = |k: u8, n: u8| CanFrame::new(0x181 + u32::from(k), &[n]).unwrap();
        for (k, d) in drives.iter_mut().enumerate() {
            d.send_burst(&[answer(k as u8, 1), answer(k as u8, 2)])
                .unwrap();
        }
        let mut got: Vec<(usize, CanFrame)> = Vec::new();
        let started = Instant::now();
        while got.len() < 6 && started.elapsed() < Duration::from_secs(2) {
            master.wait(0, Duration::from_millis(100)).unwrap();
            assert!(master
                .drain(&mut |bus, r| got.push((bus, r.frame)))
                .is_empty());
        }
        for k in 0..3u8 {
            let on_bus: Vec<CanFrame> = got
                .iter()
                .filter(|(bus, _)| *bus == usize::from(k))
                .map(|(_, f)| *f)
                .collect();
            assert_eq!(on_bus, [answer(k, 1), answer(k, 2)], "vcan{k}");
        }
        // Garbage on the key is refused and counted; the buses go on.
        b2.put(kb.virtual_can(), vec![1u8, 2, 3]).wait().unwrap();
        std::thread::sleep(Duration::from_millis(200));
        let _ = master.drain(&mut |_, _| {});
        master.bursts_refused()
    })
    .await
    .unwrap();
    assert_eq!(refused, 1, "the garbage, counted");
    // The cycle was one message, not one per bus: the watcher saw the master's SYNCs, the
    // cycle, the three drives' bursts and the garbage.
    let mut messages = Vec::new();
    while let Ok(Some(sample)) = watcher.try_recv() {
        messages.push(sample.payload().to_bytes().to_vec());
    }
    let decoded: Vec<_> = messages
        .iter()
        .filter_map(|m| hexapod_node::virtual_can::burst::decode(m))
        .collect();
    let cycles: Vec<_> = decoded.iter().filter(|b| b.buses.len() == 2).collect();
    assert_eq!(cycles.len(), 1, "the cycle as one message");
    assert_eq!(
        cycles[0]
            .buses
            .iter()
            .map(|b| b.interface)
            .collect::<Vec<_>>(),
        ["vcan0", "vcan2"]
    );
    assert_eq!(messages.len() - decoded.len(), 1, "the garbage");
    drop(b);
}
