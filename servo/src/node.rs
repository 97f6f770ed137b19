//! The `servo` process's I/O: the drives on their CAN buses (SocketCAN or the virtual bus, as
//! asked), a control thread at the configured rate on absolute deadlines, plans in and the robot
//! state and status out over Zenoh. All the logic lives in [`ServoLoop`]: this module moves
//! frames and messages and keeps time. The control thread takes its inputs from one channel and
//! gives its events to another; nothing else crosses the thread boundary.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use hexapod_bridge::transport::{BusError, CanBuses};
use hexapod_model::keys::{Process, Topic};
use hexapod_model::messages::{Imu, OperatorVerb, RobotState, ServoStatus, StepComplete, StepPlan};
use hexapod_model::{RobotKinematics, YawPitchRoll};
use hexapod_node::clock::Clock;
use hexapod_node::process::TransportChoice;
use hexapod_node::{decode_sample, Event, LocalSender, Node, ProcessArgs};
use tracing::{debug, error, info, warn};

use crate::servo_loop::{BusLayout, OperatorInput, Outbox, ServoEvent, ServoLoop, StartPose, Tick};
use crate::stand_up::StandUpEvent;

/// Command-line arguments of the servo process.
#[derive(Debug, clap::Parser)]
#[command(
    name = "hexapod-servo",
    about = "The 1 kHz servo loop over CiA 402 drives"
)]
pub struct Args {
    #[command(flatten)]
    pub process: ProcessArgs,
    /// CAN transport of every bus: never chosen for you.
    #[arg(long, value_enum, default_value = "socketcan")]
    pub transport: TransportChoice,
    /// Run the control thread under SCHED_FIFO at this priority (1-99), where permitted.
    #[arg(long, value_parser = clap::value_parser!(i32).range(1..=99))]
    pub rt_priority: Option<i32>,
    /// Pin the control thread to this CPU, where permitted.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Where the robot stands at start, X,Y,YAW (metres, metres, degrees).
    #[arg(
        long,
        default_value = "0,0,0",
        value_delimiter = ',',
        allow_hyphen_values = true
    )]
    pub start: Vec<f64>,
}

/// What the Zenoh side gives the control thread.
enum Input {
    /// A plan, and how long it took from its publisher (the Zenoh timestamp it was put with).
    Plan(Box<StepPlan>, Option<f64>),
    Imu(YawPitchRoll),
    Operator(OperatorInput),
}

/// What the control thread tells the Zenoh side.
// `Ended` is sent once; boxing every event would allocate on the real-time thread.
#[allow(clippy::large_enum_variant)]
enum Control {
    Event(ServoEvent),
    /// The thread has ended: the process stops.
    Ended,
}

/// The Zenoh side's inputs.
#[derive(Debug, Clone, Copy)]
enum Topics {
    Plan,
    Imu,
    Operator(OperatorVerb),
}

/// Run until SIGINT or SIGTERM (or a fault at bring-up).
pub async fn run(args: Args) -> Result<()> {
    let mut node = Node::<Topics, Control>::init(&args.process, Process::Servo).await?;
    let set = &node.set;
    let model = RobotKinematics::from_config(&set.robot);
    let clock = Clock::of_sim(&set.sim);
    if !clock.is_wall() && args.transport != TransportChoice::Virtual {
        anyhow::bail!(
            "{}: time_scale {} is for the simulated robot on the virtual bus; real drives run on the wall clock",
            set.dir.join("sim.toml").display(),
            clock.scale()
        );
    }
    let [x, y, yaw_deg] = <[f64; 3]>::try_from(args.start.as_slice())
        .ok()
        .filter(|v| v.iter().all(|x| x.is_finite()))
        .context("--start: give X,Y,YAW (three finite numbers)")?;
    let layouts = BusLayout::of_robot(&set.robot)?;
    let interfaces: Vec<String> = layouts.iter().map(|b| b.interface.clone()).collect();
    let buses = args
        .transport
        .open_buses(Some(&node.session), &node.keys, &interfaces)
        .with_context(|| args.transport.naming(&interfaces))?;
    let transport_name = format!("{:?}", args.transport).to_lowercase();
    info!(transport = %transport_name, buses = layouts.len(), "servo starting");
    let start = StartPose {
        x_m: x,
        y_m: y,
        yaw_rad: yaw_deg.to_radians(),
    };
    let servo = ServoLoop::new(model, &set.robot, layouts, start, &transport_name, 0)?;

    let (inputs, inputs_rx) = mpsc::channel::<Input>();
    let events = node.local();
    let realtime = (args.rt_priority, args.cpu);
    let control = std::thread::Builder::new()
        .name("servo-control".into())
        .spawn(move || {
            hexapod_node::process::apply_realtime("control thread", realtime.0, realtime.1);
            let result = control_thread(servo, buses, inputs_rx, &events, clock);
            // The thread's end is an event too: the node stops on it.
            events.send_last(Control::Ended);
            result
        })?;

    node.subscribe(Topic::StepPlan, Topics::Plan).await?;
    node.subscribe(Topic::Imu, Topics::Imu).await?;
    for (topic, verb) in [
        (Topic::OperatorGoal, OperatorVerb::Goal),
        (Topic::OperatorPause, OperatorVerb::Pause),
        (Topic::OperatorResume, OperatorVerb::Resume),
        (Topic::OperatorStop, OperatorVerb::Stop),
    ] {
        node.subscribe(topic, Topics::Operator(verb)).await?;
    }
    let state_out = node.publisher::<RobotState>(Topic::RobotState).await?;
    let status_out = node.publisher::<ServoStatus>(Topic::ServoStatus).await?;
    let complete_out = node.publisher::<StepComplete>(Topic::StepComplete).await?;
    let mut plans_refused = 0u64;
    let mut operator_refused = 0u64;
    loop {
        match node.next().await {
            Event::Sample(Topics::Plan, sample) => match decode_sample::<StepPlan>(&sample) {
                Ok(plan) => {
                    let latency_ms = hexapod_node::put_wall_ns(&sample).map(|sent_ns| {
                        (hexapod_node::clock::wall_now_ns() as f64 - sent_ns as f64) / 1e6
                    });
                    let _ = inputs.send(Input::Plan(Box::new(plan), latency_ms));
                }
                Err(e) => {
                    plans_refused += 1;
                    warn!(refused = plans_refused, "step plan refused: {e}");
                }
            },
            Event::Sample(Topics::Imu, sample) => match decode_sample::<Imu>(&sample) {
                Ok(m) => {
                    let _ = inputs.send(Input::Imu(m.orientation));
                }
                Err(e) => warn!("IMU sample refused: {e}"),
            },
            Event::Sample(Topics::Operator(verb), sample) => match operator_input(verb, &sample) {
                Ok(input) => {
                    info!(command = ?input, "operator command");
                    let _ = inputs.send(Input::Operator(input));
                }
                Err(e) => {
                    operator_refused += 1;
                    warn!(refused = operator_refused, key = %sample.key_expr(), "operator command refused: {e}");
                }
            },
            Event::Local(Control::Event(ServoEvent::State(state))) => state_out.put(&state).await?,
            Event::Local(Control::Event(ServoEvent::Status(status))) => {
                status_out.put(&status).await?
            }
            Event::Local(Control::Event(ServoEvent::StepComplete(complete))) => {
                info!(step = complete.step_index, "step complete");
                complete_out.put(&complete).await?;
            }
            Event::Local(Control::Ended) | Event::Stop => break,
            Event::Local(Control::Event(other)) => log(&other),
            Event::Query(..) | Event::Tick(_) => {}
        }
    }
    // Closing the inputs stops the control thread, which quick-stops every drive.
    drop(inputs);
    let result = tokio::task::block_in_place(|| control.join())
        .map_err(|_| anyhow::anyhow!("control thread panicked"))?;
    // What it said on the way out.
    while let Ok(event) = tokio::time::timeout(Duration::ZERO, node.next()).await {
        match event {
            Event::Local(Control::Ended) | Event::Stop => break,
            Event::Local(Control::Event(other)) => log(&other),
            _ => {}
        }
    }
    node.close().await?;
    result
}

/// An operator's sample as the servo's input: decoded and validated as its key's type.
fn operator_input(
    verb: OperatorVerb,
    sample: &zenoh::sample::Sample,
) -> Result<OperatorInput, hexapod_model::messages::MessageError> {
    Ok(match verb {
        OperatorVerb::Goal => OperatorInput::Goal(decode_sample(sample)?),
        OperatorVerb::Pause => OperatorInput::Pause(decode_sample(sample)?),
        OperatorVerb::Resume => OperatorInput::Resume(decode_sample(sample)?),
        OperatorVerb::Stop => OperatorInput::Stop(decode_sample(sample)?),
    })
}

/// The log line of an event that is not published.
fn log(event: &ServoEvent) {
    match event {
        ServoEvent::BringUpRetry { interface, error } => {
            warn!(bus = %interface, "{error}; retrying while the drives boot")
        }
        ServoEvent::BusUp { interface, drives } => {
            info!(bus = %interface, drives, "drives in Operation enabled")
        }
        ServoEvent::Running => info!("control cycle running"),
        ServoEvent::PlanAccepted { step_index } => info!(step = step_index, "plan accepted"),
        ServoEvent::PlanRepeated { step_index } => {
            debug!(step = step_index, "plan received again: already taken")
        }
        ServoEvent::PlanRefused(e) => warn!("{e}"),
        ServoEvent::QuickStop(fault) => error!("quick stop: {fault}"),
        ServoEvent::ContactsChanged {
            step_index,
            contacts,
            commanded_feet_z_m,
        } => {
            let feet_z_mm: Vec<String> = commanded_feet_z_m
                .iter()
                .map(|z| z.map_or("-".into(), |z| format!("{:.2}", z * 1e3)))
                .collect();
            debug!(
                step = step_index,
                ?contacts,
                "contacts changed; commanded feet z, mm: {}",
                feet_z_mm.join(" ")
            );
        }
        ServoEvent::StandUp(StandUpEvent::Touched { leg, reach_m }) => {
            info!(leg, reach_m, "standing up: foot on the ground")
        }
        ServoEvent::StandUp(StandUpEvent::Lifting) => {
            info!("standing up: all six feet down, lifting the body off its stand")
        }
        ServoEvent::StandUp(StandUpEvent::Levelling {
            raise_m,
            roll_rad,
            pitch_rad,
        }) => info!(
            raise_m,
            roll_deg = roll_rad.to_degrees(),
            pitch_deg = pitch_rad.to_degrees(),
            "standing up: levelling the body to the feet"
        ),
        ServoEvent::StandUp(StandUpEvent::Ready) => {}
        ServoEvent::StoodUp { body } => {
            let p = body.position();
            info!(
                x_m = p.x,
                y_m = p.y,
                z_m = p.z,
                roll_deg = body.orientation.roll_rad.to_degrees(),
                pitch_deg = body.orientation.pitch_rad.to_degrees(),
                "stood up: taking plans"
            )
        }
        ServoEvent::OdometryFailed(e) => warn!("leg odometry: {e}"),
        ServoEvent::Stopped {
            cycles_held_for_feedback,
        } => info!(cycles_held_for_feedback, "drives quick-stopped: holding"),
        ServoEvent::State(_) | ServoEvent::Status(_) | ServoEvent::StepComplete(_) => {}
    }
}

/// The control thread: moves frames between the buses and the loop, inputs in and
/// events out, on absolute deadlines. Ends when the inputs close (the process is stopping),
/// with every drive quick-stopped, or when the bring-up fails.
fn control_thread(
    mut servo: ServoLoop,
    mut buses: Box<dyn CanBuses>,
    inputs: mpsc::Receiver<Input>,
    events: &LocalSender<Topics, Control>,
    clock: Clock,
) -> Result<()> {
    let t0 = Instant::now();
    // Drive time (bring-up time-outs, heartbeats) runs on the simulated clock.
    let ms = |at: Instant| clock.simulated(at.duration_since(t0)).as_millis() as u64;
    let mut out = Outbox::default();
    let mut deadline = Instant::now();
    loop {
        loop {
            match inputs.try_recv() {
                Ok(Input::Plan(plan, latency_ms)) => {
                    if let Some(ms) = latency_ms {
                        servo.plan_latency(ms);
                    }
                    servo.plan(*plan)
                }
                Ok(Input::Imu(orientation)) => servo.imu(orientation),
                Ok(Input::Operator(command)) => servo.operator(command),
                Err(mpsc::TryRecvError::Empty) => break,
                Err(mpsc::TryRecvError::Disconnected) => {
                    servo.stop(&mut out);
                    send(&mut servo, buses.as_mut(), &out);
                    for event in out.events.drain(..) {
                        events.send(Control::Event(event));
                    }
                    return Ok(());
                }
            }
        }
        let period = clock.wall(Duration::from_secs_f64(servo.period_s()));
        let cycle_start = Instant::now();
        let now = ms(cycle_start);
        // Feedback from every bus. Answers to the last SYNC still on their way are waited
        // for up to half a period (a loaded virtual bus), so that the plan can move on in
        // this cycle rather than hold for the next.
        let wait_until = cycle_start + period / 2;
        loop {
            let errors = buses.drain(&mut |b, r| servo.receive(b, &r.frame, now));
            report(&mut servo, errors);
            let left = wait_until.saturating_duration_since(Instant::now());
            // Wait on a bus still owing answers (not a polling sleep); what comes is drained
            // on the next pass.
            let Some(b) = servo.awaiting_answers().filter(|_| !left.is_zero()) else {
                break;
            };
            if let Err(e) = buses.wait(b, left) {
                report(&mut servo, vec![e]);
            }
        }
        // The cycle's own time runs from here: the wait for feedback is the bus's.
        let work_start = Instant::now();
        let running = servo.is_running();
        servo.step(
            Tick {
                drive_ms: now,
                stamp_ns: clock.now_ns(),
            },
            &mut out,
        )?;
        send(&mut servo, buses.as_mut(), &out);
        for event in out.events.drain(..) {
            events.send(Control::Event(event));
        }
        // Absolute deadlines: a late cycle is counted and the schedule moves on.
        deadline += period;
        let late = Instant::now().saturating_duration_since(deadline);
        if running {
            servo.record_cycle(work_start.elapsed().as_secs_f64() * 1e6, !late.is_zero());
        }
        if late > period {
            deadline = Instant::now();
        } else if late.is_zero() {
            std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
        }
    }
}

/// Every bus's burst of the cycle, together; a bus that fails to send is a fault of the loop's
/// (which quick-stops).
fn send(servo: &mut ServoLoop, buses: &mut dyn CanBuses, out: &Outbox) {
    let errors = buses.send_bursts(&out.bursts);
    report(servo, errors);
}

fn report(servo: &mut ServoLoop, errors: Vec<BusError>) {
    for e in errors {
        servo.bus_error(e.bus, &e.error.to_string());
    }
}
