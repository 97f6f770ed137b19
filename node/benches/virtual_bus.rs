//! The virtual CAN buses at 1 kHz (`cargo bench -p hexapod-node --bench virtual_bus`): one
//! control cycle out and back for six buses, between two client sessions of a loopback hub (as
//! the servo and the simulated robot talk in a walk), against two floors in the same run:
//! - an empty Zenoh put and its empty answer over the same hub;
//! - the same cycle as one message per bus and direction (six each way), the form before the
//!   buses shared one burst.
//!
//! A cycle's frames are what the servo sends at 1 kHz (three RPDO1s of 6 bytes and a SYNC per
//! bus) and what the drives answer (three TPDO1s of 8 bytes and three TPDO2s of 4).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use hexapod_bridge::transport::{CanBuses, CanTransport, EachBus};
use hexapod_bridge::CanFrame;
use hexapod_model::keys::Keys;
use hexapod_node::hub::HubArgs;
use hexapod_node::virtual_can::{VirtualCanBuses, VirtualCanTransport};
use hexapod_node::SessionArgs;
use zenoh::Wait;

const BUSES: usize = 6;
const TIMEOUT: Duration = Duration::from_secs(5);

fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
}

fn interfaces() -> Vec<String> {
    (0..BUSES).map(|k| format!("vcan{k}")).collect()
}

/// The servo's frames of one cycle, bus by bus.
fn targets() -> Vec<Vec<CanFrame>> {
    (0..BUSES)
        .map(|_| {
            let mut frames: Vec<CanFrame> = (1..=3)
                .map(|n| CanFrame::new(0x200 + n, &[0x0F, 0, 1, 2, 3, 4]).unwrap())
                .collect();
            frames.push(CanFrame::new(0x080, &[]).unwrap());
            frames
        })
        .collect()
}

/// The drives' answers to one cycle, bus by bus.
fn answers() -> Vec<Vec<CanFrame>> {
    (0..BUSES)
        .map(|_| {
            (1..=3)
                .flat_map(|n| {
                    [
                        CanFrame::new(0x180 + n, &[0x37, 6, 0, 0, 1, 2, 3, 4]).unwrap(),
                        CanFrame::new(0x280 + n, &[9, 8, 7, 6]).unwrap(),
                    ]
                })
                .collect()
        })
        .collect()
}

/// Receive until `want` frames came on every bus.
fn collect(buses: &mut dyn CanBuses, want: usize) {
    let mut got = [0usize; BUSES];
    let started = std::time::Instant::now();
    while got.iter().any(|g| *g < want) {
        assert!(started.elapsed() < TIMEOUT, "answers missing: {got:?}");
        let waiting_on = got.iter().position(|g| *g < want).unwrap();
        buses.wait(waiting_on, TIMEOUT).unwrap();
        let errors = buses.drain(&mut |bus, _| got[bus] += 1);
        assert!(errors.is_empty());
    }
}

/// The drives' side in a thread: answer each cycle's targets until told to stop.
fn serve(mut drives: Box<dyn CanBuses>, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let answers = answers();
        let mut got = [0usize; BUSES];
        while !stop.load(Ordering::Relaxed) {
            let waiting_on = got.iter().position(|g| *g < 4).unwrap_or(0);
            if drives.wait(waiting_on, Duration::from_millis(50)).is_err() {
                return;
            }
            let _ = drives.drain(&mut |bus, _| got[bus] += 1);
            // A cycle each time every bus has its four frames.
            while got.iter().all(|g| *g >= 4) {
                got.iter_mut().for_each(|g| *g -= 4);
                assert!(drives.send_bursts(&answers).is_empty());
            }
        }
    })
}

fn per_bus(session: &zenoh::Session, keys: &Keys) -> Box<dyn CanBuses> {
    let each: Vec<Box<dyn CanTransport>> = interfaces()
        .iter()
        .map(|i| {
            Box::new(VirtualCanTransport::open(session, keys, i).unwrap()) as Box<dyn CanTransport>
        })
        .collect();
    Box::new(EachBus::new(each))
}

fn virtual_bus(c: &mut Criterion) {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let (hub, servo, sim) = runtime.block_on(async {
        let hub = HubArgs::loopback().open(&config_dir()).await.unwrap();
        let endpoint = hub.endpoint().to_string();
        let open = || async {
            SessionArgs::connecting_to(&endpoint)
                .open(&config_dir())
                .await
                .unwrap()
        };
        let servo = open().await;
        let sim = open().await;
        (hub, servo, sim)
    });
    let mut group = c.benchmark_group("virtual_bus");

    // The floor: an empty put and its answer, through the same hub.
    {
        let ping = servo.declare_publisher("bench/ping").wait().unwrap();
        let pong_rx = servo.declare_subscriber("bench/pong").wait().unwrap();
        let ping_rx = sim.declare_subscriber("bench/ping").wait().unwrap();
        let pong = sim.declare_publisher("bench/pong").wait().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = stop.clone();
        let echo = std::thread::spawn(move || {
            while !stop2.load(Ordering::Relaxed) {
                if let Ok(Some(_)) = ping_rx.recv_timeout(Duration::from_millis(50)) {
                    pong.put(Vec::<u8>::new()).wait().unwrap();
                }
            }
        });
        // Until the two see each other.
        while {
            ping.put(Vec::<u8>::new()).wait().unwrap();
            pong_rx
                .recv_timeout(Duration::from_millis(100))
                .unwrap()
                .is_none()
        } {}
        group.bench_function("empty put and answer", |b| {
            b.iter(|| {
                ping.put(Vec::<u8>::new()).wait().unwrap();
                pong_rx.recv_timeout(TIMEOUT).unwrap().expect("the answer");
            })
        });
        stop.store(true, Ordering::Relaxed);
        echo.join().unwrap();
    }

    let targets = targets();
    for (name, servo_side, sim_side) in [
        (
            "six buses, one message per bus each way",
            per_bus(&servo, &Keys::new("bench-a").unwrap()),
            per_bus(&sim, &Keys::new("bench-a").unwrap()),
        ),
        (
            "six buses, one burst each way",
            Box::new(
                VirtualCanBuses::open(&servo, &Keys::new("bench-b").unwrap(), &interfaces())
                    .unwrap(),
            ) as Box<dyn CanBuses>,
            Box::new(
                VirtualCanBuses::open(&sim, &Keys::new("bench-b").unwrap(), &interfaces()).unwrap(),
            ) as Box<dyn CanBuses>,
        ),
    ] {
        let mut master = servo_side;
        let stop = Arc::new(AtomicBool::new(false));
        let drives = serve(sim_side, stop.clone());
        // Until the drives answer (the sessions' routes are up), then nothing left over.
        let mut answered = 0;
        while answered == 0 {
            assert!(master.send_bursts(&targets).is_empty());
            std::thread::sleep(Duration::from_millis(100));
            let _ = master.drain(&mut |_, _| answered += 1);
        }
        std::thread::sleep(Duration::from_millis(300));
        let _ = master.drain(&mut |_, _| {});
        group.bench_function(name, |b| {
            b.iter(|| {
                assert!(master.send_bursts(&targets).is_empty());
                collect(master.as_mut(), 6);
            })
        });
        stop.store(true, Ordering::Relaxed);
        drives.join().unwrap();
    }
    group.finish();
    drop((servo, sim, hub));
}

criterion_group!(benches, virtual_bus);
criterion_main!(benches);
