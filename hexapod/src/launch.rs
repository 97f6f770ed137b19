//! `hexapod sim`: the whole stack walking. Starts the simulated robot (`hexapod-sim`), the
//! servo, perception and planner as separate processes connected over Zenoh on loopback,
//! supervises them, shows progress, and ends with a summary and a JSON report.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Args;
use hexapod_model::config::{ConfigSet, TruthConfig, TRUTH_PRESETS};
use hexapod_model::keys::{Keys, Topic};
use hexapod_model::messages::{
    PerceptionStatus, PlannerState, PlannerStatus, RobotState, ServoStatus, SimTruth, StepComplete,
};
use hexapod_node::clock::{wall_now_ns, Clock};
use hexapod_node::decode_sample;
use hexapod_node::hub::HubArgs;

use crate::deploy::DeployConfig;
use serde_json::{json, Value};
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

use hexapod_node::supervise::{Action, Exit, MemberSpec, MemberState, Restart, Supervisor};

#[derive(Debug, Args)]
pub struct SimArgs {
    /// Terrain: stairs | obstacles | rough | flat | slope | FILE.asc.
    #[arg(long, default_value = "stairs")]
    pub terrain: String,
    /// Standing start X,Y,YAW (metres, metres, degrees) [default: 1 m in from the terrain's
    /// low-x edge, centred in y, facing +x].
    #[arg(long, allow_hyphen_values = true)]
    pub start: Option<String>,
    /// Walk this far along the start heading, metres.
    #[arg(long, default_value_t = 3.0)]
    pub goal_distance: f64,
    /// Stop after this many steps.
    #[arg(long, default_value_t = 40)]
    pub max_steps: u64,
    /// Write the report here as JSON (it is printed either way).
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Give up when no step completes for this long, seconds.
    #[arg(long, default_value_t = 90.0)]
    pub stall_s: f64,
    /// Control cycle rate of the run (robot.toml's `drives.cycle_hz` in a copy of the
    /// configuration).
    #[arg(long, default_value_t = 1000.0)]
    pub cycle_hz: f64,
    /// SCHED_FIFO priority of the servo's control thread and of the simulated drives' loop
    /// (1-99; 0: normal scheduling). Where it is not permitted the processes say so and run at
    /// normal priority; on two cores the 1 kHz loop then misses about 0.3 % of its deadlines.
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(i32).range(0..=99))]
    pub rt_priority: i32,
    /// Drive heartbeat period of the run (robot.toml's `drives.heartbeat_ms`; the time-out stays
    /// its number of periods) [default: 150 ms of wall time, times the time scale]. On a loaded
    /// two-core machine the virtual bus has gone silent for 300 ms.
    #[arg(long)]
    pub heartbeat_ms: Option<u16>,
    /// Record the run's topics (all but the virtual CAN frames) into this MCAP file, as
    /// `hexapod record` does: record.toml's rate limits apply.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Write the walk's figures (as `hexapod plot`) into this directory; records the run into
    /// DIR/run.mcap unless --record names a file.
    #[arg(long)]
    pub plots: Option<PathBuf>,
    /// CAN transport of the run: `auto` takes SocketCAN when every interface of robot.toml
    /// exists on this host (vcan, say) and the Zenoh virtual bus otherwise; the report's
    /// `can_transport` says which.
    #[arg(long, value_enum, default_value = "auto")]
    pub can: CanChoice,
    /// Run simulated time this many times as fast as the wall clock, in every process alike
    /// (sim.toml's `time_scale` in the run's copy). Every periodic loop runs that much faster
    /// too: on two cores, lower --cycle-hz with it (e.g. `--time-scale 2 --cycle-hz 125`).
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// The true robot the simulator moves, which the planner and the servo never see:
    /// `exact` is robot.toml's model, `paper` the paper's error levels (sim.toml's `[truth]`
    /// says which) [default: sim.toml's `[truth]`]. The report's `truth` gives what was drawn.
    #[arg(long, value_parser = clap::builder::PossibleValuesParser::new(TRUTH_PRESETS))]
    pub truth: Option<String>,
    /// Robot id in the key expressions [default: robot.toml's id].
    #[arg(long)]
    pub robot_id: Option<String>,
    /// Mutual TLS on every link: a throwaway authority and a certificate for each process in
    /// the run's directory (printed on the first line), the hub on tls/127.0.0.1:7447 unless
    /// --hub-listen names another tls/ endpoint.
    #[arg(long)]
    pub secure: bool,
    #[command(flatten)]
    pub hub: HubArgs,
}

/// A walk that ended short of its goal, with the exit status that says how: 2 for a failure
/// of the walk (a process lost, no headway, the step limit), 128 + the signal's number when a
/// signal stopped it (130 for SIGINT, 143 for SIGTERM), as shells report.
#[derive(Debug, thiserror::Error)]
#[error("the goal was not reached: {reason}")]
pub struct WalkEnded {
    pub code: u8,
    pub reason: String,
}

impl WalkEnded {
    /// How the walk of `report` ended, unless it reached its goal.
    pub fn of(report: &Value) -> Option<Self> {
        if report["reached_goal"] == Value::Bool(true) {
            return None;
        }
        let reason = report["failure"]
            .as_str()
            .unwrap_or("the step limit")
            .to_string();
        let code = match reason.as_str() {
            "stopped by SIGINT" => 128 + 2,
            "stopped by SIGTERM" => 128 + 15,
            _ => 2,
        };
        Some(Self { code, reason })
    }
}

/// A stack of `hexapod up` that stopped, with the exit status that says how: 2 when it ended of
/// itself (a process lost), 128 + the signal's number when a signal stopped it. A robot brought
/// up has no goal of its own, so this is not a [`WalkEnded`].
#[derive(Debug, thiserror::Error)]
#[error("the stack stopped: {reason}")]
pub struct StackStopped {
    pub code: u8,
    pub reason: String,
}

/// The exit status an error of `hexapod sim` or `hexapod up` asks for, where it says how the
/// walk or the stack ended.
pub fn exit_code_of(error: &anyhow::Error) -> Option<u8> {
    error
        .downcast_ref::<WalkEnded>()
        .map(|e| e.code)
        .or_else(|| error.downcast_ref::<StackStopped>().map(|e| e.code))
}

/// How `hexapod sim` picks the CAN transport.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CanChoice {
    Auto,
    Socketcan,
    Virtual,
}

/// The transport (`--transport` of the sim and servo) for the run's interfaces, `exists`
/// telling whether the host has an interface; forcing SocketCAN without one names it.
fn choose_transport(
    interfaces: &[String],
    exists: impl Fn(&str) -> bool,
    choice: CanChoice,
) -> Result<&'static str> {
    let missing = interfaces.iter().find(|i| !exists(i));
    match (choice, missing) {
        (CanChoice::Virtual, _) | (CanChoice::Auto, Some(_)) => Ok("virtual"),
        (CanChoice::Socketcan | CanChoice::Auto, None) => Ok("socketcan"),
        (CanChoice::Socketcan, Some(i)) => {
            bail!("--can socketcan: this host has no CAN interface {i} (robot.toml)")
        }
    }
}

/// This run's copy of the configuration: the cycle rate, heartbeat period, clock (time scale
/// and its origin, shared by every process) and the true robot's preset, if named, changed on
/// the typed configuration and written by serde into a directory of its own, loaded back to
/// prove it valid.
fn run_config(
    set: &ConfigSet,
    cycle_hz: f64,
    heartbeat_ms: u16,
    time_scale: f64,
    time_origin_ns: u64,
    truth: Option<&str>,
) -> Result<ConfigSet> {
    if !(cycle_hz.is_finite() && (10.0..=1000.0).contains(&cycle_hz)) {
        bail!("--cycle-hz {cycle_hz}: give 10-1000 Hz");
    }
    if !(time_scale.is_finite() && (0.1..=10.0).contains(&time_scale)) {
        bail!("--time-scale {time_scale}: give 0.1-10");
    }
    let mut run = set.clone();
    run.robot.drives.cycle_hz = cycle_hz;
    run.robot.drives.heartbeat_ms = heartbeat_ms;
    run.sim.time_scale = time_scale;
    run.sim.time_origin_unix_ns = time_origin_ns;
    if let Some(name) = truth {
        let preset = TruthConfig::preset(name)
            .with_context(|| format!("--truth {name}: use one of {}", TRUTH_PRESETS.join(", ")))?;
        run.sim.truth = TruthConfig {
            seed: set.sim.truth.seed,
            ..preset
        };
    }
    // A plan's age is planning and transport, which take wall-clock time: K times as many
    // simulated seconds at time scale K.
    run.robot.drives.plan_max_age_s *= time_scale.max(1.0);
    let dir = std::env::temp_dir().join(format!("hexapod-sim-config-{}", std::process::id()));
    Ok(run.write_to(&dir)?)
}

/// Set in every process the launcher starts to its own process id: tests find the run's
/// processes by it, orphans too.
pub const LAUNCHER_ENV: &str = "HEXAPOD_LAUNCHER_PID";

/// The processes `hexapod sim` runs beside the simulated hardware: those of deploy.toml's
/// default role, which must run the hub (`hexapod sim` is `hexapod up` and the simulator, on
/// one host).
fn all_in_one(set: &ConfigSet) -> Result<Vec<&'static str>> {
    let deploy = DeployConfig::load(&set.deploy_path)?;
    let role = deploy.role(&deploy.default_role, &set.deploy_path)?;
    if !role.hub {
        bail!(
            "{}: hexapod sim runs the default role `{}` on one host, and it runs no hub",
            set.deploy_path.display(),
            deploy.default_role
        );
    }
    Ok(role.binaries())
}

/// The hub's arguments, and under `--secure` the run's throwaway certificates' directory.
fn secure_hub(args: &SimArgs, robot_id: &str) -> Result<(HubArgs, Option<PathBuf>)> {
    let mut hub = HubArgs {
        robot_id: Some(robot_id.to_owned()),
        ..args.hub.clone()
    };
    if !args.secure {
        return Ok((hub, None));
    }
    if hub.listen.is_empty() {
        hub.listen = vec!["tls/127.0.0.1:7447".into()];
    }
    if let Some(plain) = hub.listen.iter().find(|e| !e.starts_with("tls/")) {
        bail!("--secure: the hub listens on tls/ endpoints only, not {plain}");
    }
    let dir = std::env::temp_dir().join(format!("hexapod-sim-certs-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    hexapod_node::certs::issue(robot_id, &["127.0.0.1".into(), "localhost".into()], 1)?
        .write(&dir)?;
    hub.certs = Some(dir.clone());
    Ok((hub, Some(dir)))
}

/// A running child process of the stack.
pub(crate) struct Member {
    name: &'static str,
    child: Child,
    started: Instant,
}

/// `/proc` reports CPU times in USER_HZ ticks, which Linux fixes at 100 for user space.
const USER_HZ: f64 = 100.0;

/// User plus system CPU seconds from the text of `/proc/<pid>/stat` (fields 14 and 15; the
/// command name in field 2 may hold spaces and parentheses, so fields count from its last `)`).
fn cpu_seconds_from_stat(stat: &str) -> Option<f64> {
    let after_name = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = after_name.split_whitespace().collect();
    // After the name: field 3 (state) is index 0, so fields 14 and 15 are indices 11 and 12.
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) as f64 / USER_HZ)
}

/// CPU seconds a process has used so far (`"self"` for this one).
fn process_cpu_s(pid: &str) -> Option<f64> {
    cpu_seconds_from_stat(&std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?)
}

fn binary(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe().context("the hexapod executable's path")?;
    let path = exe.with_file_name(name);
    if !path.exists() {
        bail!(
            "{} is missing: build the workspace's binaries (cargo build --release)",
            path.display()
        );
    }
    Ok(path)
}

fn percentiles(mut v: Vec<f64>) -> Value {
    if v.is_empty() {
        return json!(null);
    }
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    json!({ "p50": at(0.5), "p99": at(0.99), "max": v[v.len() - 1] })
}

/// What the walk has seen so far.
#[derive(Default)]
struct Tally {
    steps: u64,
    distance_m: f64,
    min_margin_m: Option<f64>,
    min_planned_margin_m: Option<f64>,
    collisions: u64,
    penetrations: u64,
    screw_violations: u64,
    screw_range_m: Option<[[[f64; 2]; 3]; 6]>,
    infeasible: std::collections::BTreeSet<u64>,
    plan_ms: Vec<f64>,
    qp_ms: Vec<f64>,
    /// From a depth frame's exposure to the elevation map with it put by perception.
    perception_latency_ms: Vec<f64>,
    /// Perception's latest status: where a frame's time went, stage by stage.
    perception: Option<PerceptionStatus>,
    last_map_stamp_ns: u64,
    planned_steps: std::collections::BTreeSet<u64>,
    deadline_misses: u64,
    /// The servo's control cycle work over the run, microseconds.
    cycle_time_us: hexapod_model::stats::Percentiles,
    /// The furthest the servo's acceleration limit held a command off the plan.
    peak_accel_lag_m: f64,
    can_transport: String,
    reached_goal: bool,
    failure: Option<String>,
    in_collision: bool,
    in_penetration: bool,
    in_violation: bool,
    /// The planner's D_stab: the sim's margin below it is a dip, reported with what the robot
    /// stood on.
    margin_floor_m: f64,
    margin_dips: u64,
    in_margin_dip: bool,
    /// The sample with the least margin: when, in which step, on which feet.
    least_margin: Option<Value>,
    started_ns: u64,
    /// Touchdowns on an edge or a steep cell, by the sim's own check.
    edge_touchdowns: u64,
    /// Slips: a foot sliding over its friction, counted once until a truth in which it did not.
    slips: u64,
    /// The legs slipping by the newest truth.
    slipping: Vec<u8>,
    /// How far each foot slid over the walk, metres: what tells a creep from a skid.
    slid_m: [f64; 6],
    /// The standing start (x, y, yaw): distance is measured along its heading.
    start: (f64, f64, f64),
    /// Where the body is, by the newest truth.
    body_position_m: Option<[f64; 3]>,
    seen_state: bool,
    /// The least margin of the step under way.
    step_margin_m: Option<f64>,
    /// When the stand let go of the body (its feet carried it), from the first truth.
    stood_up_s: Option<f64>,
    /// The feet on the ground, and whether the stand still held the body, by the newest truth.
    final_contacts: Option<[bool; 6]>,
    final_on_stand: bool,
    /// Where the walk last made headway: (step count, distance).
    headway: (u64, f64),
    /// When a step last completed, on the run's clock; `None` until the next look at the time.
    last_progress_ns: Option<u64>,
}

/// When the walk is over, besides a failure.
struct WalkLimits {
    goal_distance_m: f64,
    max_steps: u64,
    /// No step completed for this long (a minute more before the first robot state).
    stall_s: f64,
}

impl Tally {
    fn truth(&mut self, t: &SimTruth) {
        let p = t.body_pose.position_m;
        self.body_position_m = Some(p);
        self.final_contacts = Some(t.contacts);
        self.final_on_stand = t.on_stand;
        let (x0, y0, yaw) = self.start;
        self.distance_m = (p[0] - x0) * yaw.cos() + (p[1] - y0) * yaw.sin();
        let stamp_ns = t.header.timestamp.as_nanos();
        if self.started_ns == 0 {
            self.started_ns = stamp_ns;
        }
        // On its stand the robot is not yet on a support: the margin counts from the stand-up.
        if !t.on_stand {
            self.stood_up_s
                .get_or_insert(stamp_ns.saturating_sub(self.started_ns) as f64 / 1e9);
            self.margin(t, stamp_ns);
        }
        // A foot sliding over several truths is one slip: counted at its onset.
        let mut slipping: Vec<u8> = t.slips.clone();
        slipping.sort_unstable();
        slipping.dedup();
        let onsets: Vec<u8> = slipping
            .iter()
            .copied()
            .filter(|leg| !self.slipping.contains(leg))
            .collect();
        if !onsets.is_empty() {
            self.slips += onsets.len() as u64;
            eprintln!("sim: legs {onsets:?} slipped (step {})", self.steps);
        }
        self.slipping = slipping;
        for (total, slid) in self.slid_m.iter_mut().zip(t.slid_m) {
            *total += slid;
        }
        for leg in &t.edge_touchdowns {
            self.edge_touchdowns += 1;
            eprintln!(
                "sim: leg {leg} touched down on an edge or a steep cell (step {})",
                self.steps
            );
        }
        // Events, counted at their onset.
        let colliding = !t.collisions.is_empty();
        if colliding && !self.in_collision {
            self.collisions += 1;
            eprintln!("sim: collision: {}", t.collisions.join("; "));
        }
        self.in_collision = colliding;
        let penetrating = t.penetration_m > 0.01;
        if penetrating && !self.in_penetration {
            self.penetrations += 1;
            eprintln!("sim: a foot {:.3} m into the terrain", t.penetration_m);
        }
        self.in_penetration = penetrating;
        let violating = !t.screw_violations.is_empty();
        if violating && !self.in_violation {
            self.screw_violations += 1;
            eprintln!("sim: {}", t.screw_violations.join("; "));
        }
        self.in_violation = violating;
        let range = self
            .screw_range_m
            .get_or_insert(t.screws_m.map(|l| l.map(|s| [s, s])));
        for (leg, screws) in t.screws_m.iter().enumerate() {
            for (k, s) in screws.iter().enumerate() {
                range[leg][k][0] = range[leg][k][0].min(*s);
                range[leg][k][1] = range[leg][k][1].max(*s);
            }
        }
        if let Some(f) = &t.failure {
            self.failure.get_or_insert(format!("sim: {f}"));
        }
    }

    fn margin(&mut self, t: &SimTruth, stamp_ns: u64) {
        let margin_m = t.stability_margin_m;
        self.step_margin_m = Some(self.step_margin_m.map_or(margin_m, |m| m.min(margin_m)));
        if self.min_margin_m.is_none_or(|m| margin_m < m) {
            self.min_margin_m = Some(margin_m);
            self.least_margin = Some(self.margin_sample(t, stamp_ns));
        }
        let dipping = margin_m < self.margin_floor_m;
        if dipping && !self.in_margin_dip {
            self.margin_dips += 1;
            eprintln!(
                "sim: stability margin {margin_m:.3} m, below D_stab {:.3} m: {}",
                self.margin_floor_m,
                self.margin_sample(t, stamp_ns)
            );
        }
        self.in_margin_dip = dipping;
    }

    /// What the robot stood on at a truth sample, for a report.
    fn margin_sample(&self, t: &SimTruth, stamp_ns: u64) -> Value {
        let legs: Vec<usize> = (0..6).filter(|i| t.contacts[*i]).map(|i| i + 1).collect();
        json!({
            "stability_margin_m": t.stability_margin_m,
            "time_s": stamp_ns.saturating_sub(self.started_ns) as f64 / 1e9,
            "step": self.steps,
            "legs_in_contact": legs,
            "body_position_m": t.body_pose.position_m,
            "feet_m": t.feet_m,
        })
    }

    fn planner(&mut self, s: &PlannerStatus) {
        match s.state {
            PlannerState::Planned if self.planned_steps.insert(s.step_index) => {
                self.plan_ms.push(s.plan_ms);
                self.qp_ms.push(s.qp_ms);
                if let Some(plan) = &s.plan {
                    let m = plan.min_stability_margin_m;
                    self.min_planned_margin_m =
                        Some(self.min_planned_margin_m.map_or(m, |x| x.min(m)));
                }
            }
            PlannerState::Failed if self.infeasible.insert(s.step_index) => {
                eprintln!("planner: step {}: {}", s.step_index, s.message);
            }
            PlannerState::GoalReached => self.reached_goal = true,
            _ => {}
        }
    }

    fn servo(&mut self, st: &ServoStatus) {
        self.deadline_misses = st.deadline_misses;
        self.cycle_time_us = st.run_cycle_time_us;
        self.peak_accel_lag_m = self.peak_accel_lag_m.max(st.peak_accel_lag_m);
        self.can_transport = st.can_transport.clone();
        if let Some(f) = &st.fault {
            self.failure.get_or_insert(format!("servo: {f}"));
        }
    }

    /// A map stamped `stamp_ns` (with its newest frame) was put at `put_ns`. One republished
    /// without a new frame says nothing of latency.
    fn map(&mut self, stamp_ns: u64, put_ns: u64) {
        if stamp_ns > self.last_map_stamp_ns {
            self.last_map_stamp_ns = stamp_ns;
            self.perception_latency_ms
                .push((put_ns as f64 - stamp_ns as f64) / 1e6);
        }
    }

    fn step_complete(&mut self, c: &StepComplete) {
        self.steps = self.steps.max(c.step_index + 1);
        self.last_progress_ns = None;
        eprintln!(
            "step {:>3}: {:5.2} m, margin {:.3} m (min this step), plan {:.1} ms",
            c.step_index,
            self.distance_m,
            self.step_margin_m.unwrap_or(f64::NAN),
            self.plan_ms.last().copied().unwrap_or(f64::NAN)
        );
        self.step_margin_m = None;
    }

    /// Whether the walk is over at `now_ns`: the goal reached, a failure (no headway, no step
    /// for too long), or the step limit.
    fn over(&mut self, limits: &WalkLimits, now_ns: u64) -> bool {
        if self.distance_m >= limits.goal_distance_m - 0.05 {
            self.reached_goal = true;
        }
        if self.distance_m > self.headway.1 + STALL_DISTANCE_M {
            self.headway = (self.steps, self.distance_m);
        } else if self.steps >= self.headway.0 + STALL_STEPS {
            self.failure.get_or_insert(format!(
                "no headway: {STALL_STEPS} steps moved the body less than {STALL_DISTANCE_M} m"
            ));
        }
        if self.reached_goal || self.failure.is_some() || self.steps >= limits.max_steps {
            return true;
        }
        let limit_s = if self.seen_state {
            limits.stall_s
        } else {
            limits.stall_s + 60.0
        };
        let since_ns = *self.last_progress_ns.get_or_insert(now_ns);
        if now_ns.saturating_sub(since_ns) as f64 / 1e9 > limit_s {
            self.failure = Some(format!("no step completed for {limit_s:.0} s"));
            return true;
        }
        false
    }
}

/// A walk that takes this many steps without moving the body this far has stalled (stepping in
/// place in front of an obstacle it cannot pass).
const STALL_STEPS: u64 = 6;
const STALL_DISTANCE_M: f64 = 0.02;

pub fn run(set: &ConfigSet, args: &SimArgs) -> Result<Value> {
    if !(args.goal_distance.is_finite() && args.goal_distance > 0.0) {
        bail!("--goal-distance must be a positive number of metres");
    }
    let terrain = hexapod_terrain::named_or_file(
        &args.terrain,
        set.sim.terrain.seed,
        &hexapod_terrain::AscLimits::configured(set.sim.terrain.max_cells),
    )?;
    let start = hexapod_sim::node::start_pose(args.start.as_deref(), &terrain)?;
    let goal = (
        start.0 + args.goal_distance * start.2.cos(),
        start.1 + args.goal_distance * start.2.sin(),
    );
    crate::runtime()?.block_on(walk(set, args, start, goal))
}

/// The launcher's subscriptions: what the walk's tally reads.
struct Subscriptions {
    truths: Subscriber<RingChannelHandler<Sample>>,
    planner_statuses: Subscriber<RingChannelHandler<Sample>>,
    servo_statuses: Subscriber<RingChannelHandler<Sample>>,
    completions: Subscriber<RingChannelHandler<Sample>>,
    maps: Subscriber<RingChannelHandler<Sample>>,
    perception_statuses: Subscriber<RingChannelHandler<Sample>>,
    states: Subscriber<RingChannelHandler<Sample>>,
}

impl Subscriptions {
    async fn declare(session: &zenoh::Session, keys: &Keys) -> Result<Self> {
        let subscribe = |topic: Topic, capacity: usize| async move {
            session
                .declare_subscriber(keys.topic(topic))
                .with(RingChannel::new(capacity))
                .await
                .map_err(anyhow::Error::msg)
        };
        Ok(Self {
            truths: subscribe(Topic::SimTruth, 256).await?,
            planner_statuses: subscribe(Topic::PlannerStatus, 256).await?,
            servo_statuses: subscribe(Topic::ServoStatus, 256).await?,
            completions: subscribe(Topic::StepComplete, 256).await?,
            maps: subscribe(Topic::ElevationMap, 16).await?,
            perception_statuses: subscribe(Topic::PerceptionStatus, 16).await?,
            states: subscribe(Topic::RobotState, 4).await?,
        })
    }

    /// Everything that arrived since the last call, into the tally.
    fn drain(&self, tally: &mut Tally, clock: &Clock) {
        while let Ok(Some(s)) = self.truths.try_recv() {
            if let Ok(t) = decode_sample::<SimTruth>(&s) {
                tally.truth(&t);
            }
        }
        while let Ok(Some(s)) = self.planner_statuses.try_recv() {
            if let Ok(p) = decode_sample::<PlannerStatus>(&s) {
                tally.planner(&p);
            }
        }
        while let Ok(Some(s)) = self.servo_statuses.try_recv() {
            if let Ok(st) = decode_sample::<ServoStatus>(&s) {
                tally.servo(&st);
            }
        }
        while let Ok(Some(s)) = self.maps.try_recv() {
            // Its put, not this loop's drain of it: the drain runs every 100 ms.
            let put_ns = hexapod_node::put_wall_ns(&s).map(|wall_ns| clock.at(wall_ns));
            if let (Ok(m), Some(put_ns)) = (
                decode_sample::<hexapod_model::messages::ElevationMap>(&s),
                put_ns,
            ) {
                tally.map(m.0.header.timestamp.as_nanos(), put_ns);
            }
        }
        while let Ok(Some(s)) = self.perception_statuses.try_recv() {
            if let Ok(p) = decode_sample::<PerceptionStatus>(&s) {
                tally.perception = Some(p);
            }
        }
        while let Ok(Some(s)) = self.states.try_recv() {
            tally.seen_state |= decode_sample::<RobotState>(&s).is_ok();
        }
        while let Ok(Some(s)) = self.completions.try_recv() {
            if let Ok(c) = decode_sample::<StepComplete>(&s) {
                tally.step_complete(&c);
            }
        }
    }
}

/// Record the stack's topics into `path` until `stop` says so. Subscribed before anything
/// starts, so the recording holds the whole run.
fn start_recorder(
    set: &ConfigSet,
    session: &zenoh::Session,
    keys: &Keys,
    path: &Path,
    stop: tokio::sync::watch::Receiver<bool>,
) -> Result<tokio::task::JoinHandle<Result<hexapod_recording::record::RecordStats>>> {
    let views = hexapod_recording::views::Views::from_set(set)?;
    let session = session.clone();
    // The stack's topics; not the virtual CAN buses' frames (thousands a second).
    let keys: Vec<String> = Topic::ALL.iter().map(|t| keys.topic(*t)).collect();
    let path = path.to_owned();
    let limits = hexapod_recording::record::RateLimits::from_config(&set.record);
    Ok(tokio::spawn(async move {
        crate::recording::record_until(&session, &keys, &path, (views, limits), stop, false)
            .await
            .with_context(|| format!("recording {}", path.display()))
    }))
}

/// The stack's processes (`binaries`, the hardware's `hexapod-sim` among them where it is
/// simulated), as the supervisor starts them: the hardware first (the servo's bring-up needs
/// the drives), the planner last. The perception and the planner are restarted when they exit:
/// the servo holds the robot on six feet meanwhile, and both take up their state from the
/// servo's. The servo is not: its drives have quick-stopped by themselves (the master's
/// heartbeat is gone), and bringing them up again from wherever they stand is a decision for an
/// operator, so its exit ends the run. The hardware's exit ends it too.
pub(crate) fn stack_members(binaries: &[&'static str]) -> Vec<MemberSpec> {
    [
        ("hexapod-sim", Restart::Never),
        ("hexapod-servo", Restart::Never),
        ("hexapod-perception", Restart::TRANSIENT),
        ("hexapod-planner", Restart::TRANSIENT),
    ]
    .into_iter()
    .filter(|(name, _)| binaries.contains(name))
    .map(|(name, restart)| MemberSpec {
        name,
        restart,
        // The robot stops moving before anything else goes.
        stops_first: name == "hexapod-servo",
    })
    .collect()
}

/// A process of the stack gets SIGTERM when the launcher dies, however it dies (SIGKILL, a
/// crash, the OOM killer), and so stops as it does on the launcher's own SIGTERM (the servo
/// quick-stops its drives): none is left running as an orphan, the robot walking on. The
/// kernel ties the signal to the thread that forked: the launchers spawn from the future their
/// main thread blocks on, which lives as long as they do (a runtime's worker could end first).
fn ends_with_the_launcher(command: &mut Command) {
    use std::os::unix::process::CommandExt;
    let launcher = nix::unistd::getpid();
    // SAFETY: between fork and exec only prctl(2) and getppid(2), async-signal-safe system
    // calls, and no allocation (the error is a raw OS error).
    unsafe {
        command.pre_exec(move || {
            nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM)
                .map_err(std::io::Error::from)?;
            // The launcher died before the signal was asked for: it will never come.
            if nix::unistd::getppid() != launcher {
                return Err(std::io::Error::from(nix::errno::Errno::ESRCH));
            }
            Ok(())
        });
    }
}

/// The shell around the supervisor: spawns what it says, tells it of exits, stops in its order.
pub(crate) struct Stack {
    /// The command whose lines these are (`sim`, `up`).
    pub label: &'static str,
    pub supervisor: Supervisor,
    pub members: Vec<Member>,
    /// Each process's command line, by name.
    pub commands: Vec<(&'static str, Vec<String>)>,
    pub config_dir: String,
    pub endpoint: String,
    pub robot_id: String,
    /// Under mutual TLS, the certificates' directory every process presents its own from.
    pub certs_dir: Option<PathBuf>,
    pub began: Instant,
}

impl Stack {
    pub fn spawn(&mut self, name: &'static str) -> Result<()> {
        let extra = self
            .commands
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, a)| a.clone())
            .unwrap_or_default();
        let mut command = Command::new(binary(name)?);
        ends_with_the_launcher(&mut command);
        let child = command
            .args(["--config-dir", &self.config_dir])
            .args(["--connect", &self.endpoint])
            .args(["--robot-id", &self.robot_id])
            .args(
                self.certs_dir
                    .iter()
                    .flat_map(|d| [std::ffi::OsStr::new("--certs"), d.as_os_str()]),
            )
            .args(&extra)
            .env(LAUNCHER_ENV, std::process::id().to_string())
            .env(
                "RUST_LOG",
                std::env::var("RUST_LOG").unwrap_or("warn".into()),
            )
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        self.members.retain(|m| m.name != name);
        self.members.push(Member {
            name,
            child,
            started: Instant::now(),
        });
        self.supervisor
            .started(name, self.began.elapsed().as_secs_f64());
        Ok(())
    }

    /// Carry out the supervisor's actions; the reason the run ended, if it did.
    pub fn act(&mut self, actions: Vec<Action>) -> Option<String> {
        let mut ended = None;
        let mut queue = std::collections::VecDeque::from(actions);
        while let Some(action) = queue.pop_front() {
            match action {
                Action::Start(name) => {
                    if let Err(e) = self.spawn(name) {
                        queue.extend(self.supervisor.failed_to_start(name, &format!("{e:#}")));
                    }
                }
                Action::EndRun { reason } => ended = Some(reason),
                Action::Restarting {
                    name,
                    exit,
                    after_s,
                    restarts,
                } => eprintln!(
                    "{}: {name} exited ({exit}): restarting in {after_s:.1} s (restart {restarts} within the window)",
                    self.label
                ),
            }
        }
        ended
    }

    /// Exits since the last call and restarts now due; the reason the run ended, if it did.
    pub fn poll(&mut self) -> Option<String> {
        let now_s = self.began.elapsed().as_secs_f64();
        let mut actions = Vec::new();
        let supervisor = &mut self.supervisor;
        self.members.retain_mut(|m| match m.child.try_wait() {
            Ok(Some(status)) => {
                actions.extend(supervisor.exited(m.name, Exit::of(status), now_s));
                false
            }
            _ => true,
        });
        actions.extend(self.supervisor.poll(now_s));
        self.act(actions)
    }

    /// Each process's CPU use over its life, as a share of one core, and this launcher's.
    fn cpu_share(&self) -> serde_json::Map<String, Value> {
        self.members
            .iter()
            .filter_map(|m| {
                let cpu_s = process_cpu_s(&m.child.id().to_string())?;
                Some((
                    m.name.to_string(),
                    json!(cpu_s / m.started.elapsed().as_secs_f64()),
                ))
            })
            .chain(process_cpu_s("self").map(|cpu_s| {
                (
                    "hexapod".to_string(),
                    json!(cpu_s / self.began.elapsed().as_secs_f64()),
                )
            }))
            .collect()
    }

    /// Stop every process in the supervisor's order. When the servo is already gone (it
    /// exited by itself), the simulated hardware runs on for `drives_react` first: its drives
    /// notice the master's heartbeat missing and react by themselves, as a robot's would.
    pub async fn stop(&mut self, reason: &str, drives_react: Duration) {
        let servo_lost = matches!(
            self.supervisor.state("hexapod-servo"),
            Some(MemberState::Exited(_))
        );
        self.supervisor.end(reason.to_string());
        let order: Vec<&'static str> = self.supervisor.stop_order().collect();
        for name in order {
            if name == "hexapod-sim" && servo_lost {
                eprintln!(
                    "{}: the servo is gone: the drives' own reaction to its lost heartbeat within {:.1} s",
                    self.label,
                    drives_react.as_secs_f64()
                );
                tokio::time::sleep(drives_react).await;
            }
            if let Some(m) = self.members.iter_mut().find(|m| m.name == name) {
                stop(m, self.label).await;
            }
        }
    }
}

/// SIGINT or SIGTERM to the launcher, as an event of its loop.
pub(crate) struct Signals {
    interrupt: tokio::signal::unix::Signal,
    terminate: tokio::signal::unix::Signal,
}

impl Signals {
    pub fn new() -> Result<Self> {
        use tokio::signal::unix::{signal, SignalKind};
        Ok(Self {
            interrupt: signal(SignalKind::interrupt()).context("SIGINT handler")?,
            terminate: signal(SignalKind::terminate()).context("SIGTERM handler")?,
        })
    }

    pub async fn recv(&mut self) -> &'static str {
        tokio::select! {
            _ = self.interrupt.recv() => "SIGINT",
            _ = self.terminate.recv() => "SIGTERM",
        }
    }
}

async fn walk(
    set: &ConfigSet,
    args: &SimArgs,
    start: (f64, f64, f64),
    goal: (f64, f64),
) -> Result<Value> {
    let mut signals = Signals::new()?;
    let interfaces: Vec<String> = set
        .robot
        .legs
        .iter()
        .map(|l| l.can_interface.clone())
        .collect();
    // A scaled clock is for the virtual bus only (SocketCAN drives run on the wall clock).
    let choice = match args.can {
        CanChoice::Auto if args.time_scale != 1.0 => CanChoice::Virtual,
        other => other,
    };
    let transport = choose_transport(
        &interfaces,
        |i| Path::new("/sys/class/net").join(i).exists(),
        choice,
    )?;
    if transport == "socketcan" && args.time_scale != 1.0 {
        bail!("--time-scale needs the virtual bus (--can virtual): SocketCAN drives run on the wall clock");
    }
    let robot_id = args.robot_id.clone().unwrap_or(set.robot.id.clone());
    let (hub_args, certs_dir) = secure_hub(args, &robot_id)?;
    let hub = hub_args.open(&set.dir).await?;
    let endpoint = hub.endpoint().to_string();
    let session = hub.session;
    let keys = Keys::new(&robot_id)?;
    let subscriptions = Subscriptions::declare(&session, &keys).await?;

    let (stop_recording, recording_stopped) = tokio::sync::watch::channel(false);
    let record_path = args
        .record
        .clone()
        .or_else(|| args.plots.as_ref().map(|dir| dir.join("run.mcap")));
    if let (Some(dir), None) = (&args.plots, &args.record) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
    }
    let recorder = match &record_path {
        Some(path) => Some(start_recorder(
            set,
            &session,
            &keys,
            path,
            recording_stopped,
        )?),
        None => None,
    };

    let origin_ns = wall_now_ns();
    let clock = Clock::scaled(args.time_scale, origin_ns)
        .with_context(|| format!("--time-scale {}", args.time_scale))?;
    let heartbeat_ms = args
        .heartbeat_ms
        .unwrap_or((150.0 * args.time_scale.clamp(0.1, 10.0)).round() as u16);
    let run = run_config(
        set,
        args.cycle_hz,
        heartbeat_ms,
        args.time_scale,
        origin_ns,
        args.truth.as_deref(),
    )?;
    // The simulator draws the same robot from the same configuration; drawn here too, a truth
    // that cannot be built fails before anything starts, and the report says what it was.
    let model = hexapod_model::RobotModel::from_config(&run.robot).context("robot model")?;
    let truth = hexapod_sim::TrueRobot::of(&model, &run)?.summary().clone();
    let start_arg = format!("{},{},{}", start.0, start.1, start.2.to_degrees());
    let goal_arg = format!("{},{}", goal.0, goal.1);
    let owned = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    let realtime = match args.rt_priority {
        0 => Vec::new(),
        p => owned(&["--rt-priority", &p.to_string()]),
    };
    let mut binaries = vec!["hexapod-sim"];
    binaries.extend(all_in_one(set)?);
    let mut stack = Stack {
        label: "sim",
        supervisor: Supervisor::new(stack_members(&binaries)),
        members: Vec::new(),
        commands: vec![
            (
                "hexapod-sim",
                [
                    owned(&[
                        "--terrain",
                        &args.terrain,
                        "--start",
                        &start_arg,
                        "--transport",
                        transport,
                    ]),
                    realtime.clone(),
                ]
                .concat(),
            ),
            (
                "hexapod-servo",
                [
                    owned(&["--transport", transport, "--start", &start_arg]),
                    realtime,
                ]
                .concat(),
            ),
            ("hexapod-planner", owned(&["--goal", &goal_arg])),
        ],
        config_dir: run.dir.to_str().context("config dir path")?.to_string(),
        endpoint: endpoint.clone(),
        robot_id: robot_id.clone(),
        certs_dir: certs_dir.clone(),
        began: Instant::now(),
    };
    let mut tally = Tally {
        margin_floor_m: set.planner.program.stability_margin_m,
        start,
        ..Tally::default()
    };
    let started = stack.supervisor.start();
    if let Some(reason) = stack.act(started) {
        tally.failure.get_or_insert(reason);
    }
    eprintln!(
        "sim: {} from ({:.2}, {:.2}) heading {:.0} deg, goal {:.1} m ahead; robot {robot_id} on {endpoint}, {transport} CAN{}",
        args.terrain,
        start.0,
        start.1,
        start.2.to_degrees(),
        args.goal_distance,
        certs_dir
            .as_ref()
            .map(|d| format!("; certificates in {}", d.display()))
            .unwrap_or_default()
    );

    let limits = WalkLimits {
        goal_distance_m: args.goal_distance,
        max_steps: args.max_steps,
        stall_s: args.stall_s,
    };
    while tally.failure.is_none() {
        tokio::select! {
            _ = tokio::time::sleep(Duration::from_millis(100)) => {}
            signal = signals.recv() => {
                tally.failure = Some(format!("stopped by {signal}"));
                break;
            }
        }
        if let Some(reason) = stack.poll() {
            tally.failure.get_or_insert(reason);
        }
        subscriptions.drain(&mut tally, &clock);
        if tally.over(&limits, clock.now_ns()) {
            break;
        }
    }
    let cpu_share = stack.cpu_share();
    let restarts: serde_json::Map<String, Value> = stack
        .supervisor
        .all_restarts()
        .map(|(name, n)| (name.to_string(), json!(n)))
        .collect();
    // The drives' heartbeat time-out (of the run's configuration) and some slack.
    let drives_react = Duration::from_millis(run.robot.drives.heartbeat_timeout_ms() + 500);
    stack
        .stop(
            tally.failure.as_deref().unwrap_or("the walk ended"),
            drives_react,
        )
        .await;
    // Simulated seconds (the wall clock's times the time scale).
    let wall_s = stack.began.elapsed().as_secs_f64();
    let duration_s = wall_s * clock.scale();
    let _ = std::fs::remove_dir_all(&run.dir);
    if let Some(dir) = &certs_dir {
        let _ = std::fs::remove_dir_all(dir);
    }
    if let Some(task) = recorder {
        let _ = stop_recording.send(true);
        let stats = task.await??;
        eprintln!(
            "sim: recorded {} messages ({:.1} MB) on {} channels to {}",
            stats.messages,
            stats.bytes as f64 / 1e6,
            stats.channels,
            record_path
                .as_ref()
                .map_or("?".into(), |p| p.display().to_string())
        );
        if let (Some(dir), Some(path)) = (&args.plots, &record_path) {
            for figure in crate::plot_recording(set, path, dir)? {
                eprintln!("sim: wrote {}", figure.display());
            }
        }
    }
    let mut report = report(
        &tally,
        args,
        duration_s,
        wall_s,
        heartbeat_ms,
        cpu_share,
        restarts,
    );
    report["truth"] = serde_json::to_value(&truth)?;
    let t = &tally;
    eprintln!(
        "sim: {} after {} steps, {:.2} m in {:.0} s; min margin {:.3} m; {} collisions, {} penetrations, {} screw violations{}",
        if t.reached_goal { "goal reached" } else { "stopped" },
        t.steps,
        t.distance_m,
        duration_s,
        t.min_margin_m.unwrap_or(f64::NAN),
        t.collisions,
        t.penetrations,
        t.screw_violations,
        t.failure.as_ref().map(|f| format!("; {f}")).unwrap_or_default()
    );
    if let Some(path) = &args.report {
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(report)
}

/// The walk's JSON report.
fn report(
    t: &Tally,
    args: &SimArgs,
    duration_s: f64,
    wall_s: f64,
    heartbeat_ms: u16,
    cpu_share: serde_json::Map<String, Value>,
    restarts: serde_json::Map<String, Value>,
) -> Value {
    json!({
        "terrain": args.terrain,
        "reached_goal": t.reached_goal,
        "steps": t.steps,
        "distance_m": t.distance_m,
        "body_position_m": t.body_position_m,
        "duration_s": duration_s,
        "stood_up_s": t.stood_up_s,
        "final_contacts": t.final_contacts,
        "final_on_stand": t.final_on_stand,
        "min_stability_margin_m": t.min_margin_m,
        "min_planned_margin_m": t.min_planned_margin_m,
        "least_margin": t.least_margin,
        "margin_dips": t.margin_dips,
        "edge_touchdowns": t.edge_touchdowns,
        "slips": t.slips,
        "slid_m": t.slid_m,
        "collisions": t.collisions,
        "penetrations": t.penetrations,
        "screw_violations": t.screw_violations,
        "screw_range_m": t.screw_range_m,
        "infeasible_steps": t.infeasible.len(),
        "failure": t.failure,
        "plan_ms": percentiles(t.plan_ms.clone()),
        "qp_ms": percentiles(t.qp_ms.clone()),
        "perception_latency_ms": percentiles(t.perception_latency_ms.clone()),
        "perception_stages_ms": t.perception.as_ref().map(perception_stages),
        "cpu_share": cpu_share,
        "restarts": restarts,
        "speed_m_s": t.distance_m / duration_s,
        "servo_deadline_misses": t.deadline_misses,
        // Each control cycle's work (the period is 1 / cycle_hz), over the whole run.
        "servo_cycle_time_us": t.cycle_time_us,
        "servo_accel_lag_m": t.peak_accel_lag_m,
        "can_transport": t.can_transport,
        "cycle_hz": args.cycle_hz,
        "rt_priority": args.rt_priority,
        "time_scale": args.time_scale,
        "wall_s": wall_s,
        "heartbeat_ms": heartbeat_ms,
    })
}

/// Where a depth frame's time went on its way into a published map, from perception's status:
/// the camera's (in simulation the rendering), the transport, and perception's own stages.
fn perception_stages(p: &PerceptionStatus) -> Value {
    json!({
        "camera": p.camera_ms,
        "transport": p.transport_ms,
        "decode": p.decode_ms,
        "pose_wait": p.pose_wait_ms,
        "fuse": p.fuse_ms,
        "publish": p.publish_ms,
        "exposure_to_map": p.exposure_to_map_ms,
        "inputs_fused": p.inputs_fused,
        "inputs_refused": p.inputs_refused,
        "inputs_held_for_pose": p.inputs_held_for_pose,
    })
}

/// SIGTERM, then SIGKILL after 5 s.
async fn stop(m: &mut Member, label: &str) {
    if let Ok(Some(_)) = m.child.try_wait() {
        return;
    }
    eprintln!("{label}: stopping {}", m.name);
    let pid = nix::unistd::Pid::from_raw(m.child.id() as i32);
    let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
    for _ in 0..50 {
        if let Ok(Some(_)) = m.child.try_wait() {
            return;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    eprintln!("{label}: {} ignored SIGTERM: killed", m.name);
    let _ = m.child.kill();
    let _ = m.child.wait();
}

#[cfg(test)]
mod tests {
    use super::*;
    use hexapod_recording::testing::truth_with;

    #[test]
    fn the_transport_is_socketcan_only_where_every_interface_exists() {
        let interfaces: Vec<String> = (0..6).map(|k| format!("vcan{k}")).collect();
        let all = |_: &str| true;
        let five = |i: &str| i != "vcan5";
        assert_eq!(
            choose_transport(&interfaces, all, CanChoice::Auto).unwrap(),
            "socketcan"
        );
        assert_eq!(
            choose_transport(&interfaces, five, CanChoice::Auto).unwrap(),
            "virtual"
        );
        assert_eq!(
            choose_transport(&interfaces, all, CanChoice::Virtual).unwrap(),
            "virtual"
        );
        let forced = choose_transport(&interfaces, five, CanChoice::Socketcan);
        assert!(forced.unwrap_err().to_string().contains("vcan5"));
    }

    #[test]
    fn the_tally_counts_margin_dips_at_their_onset_and_keeps_the_least_margin_sample() {
        let mut tally = Tally {
            margin_floor_m: 0.125,
            ..Tally::default()
        };
        let all = [true; 6];
        let tripod = [true, false, true, false, true, false];
        let mut tipped = tripod;
        tipped[4] = false;
        tipped[1] = true;
        // On its stand the robot has no support yet: not a dip, not the least margin.
        let mut on_stand = truth_with(-1.0, [false; 6], 9);
        on_stand.on_stand = true;
        tally.truth(&on_stand);
        assert_eq!((tally.margin_dips, tally.min_margin_m), (0, None));
        for (k, (m, c)) in [
            (0.30, all),
            (0.12, tripod),
            (0.03, tipped),
            (0.05, tipped),
            (0.20, all),
            (0.11, tripod),
        ]
        .into_iter()
        .enumerate()
        {
            tally.truth(&truth_with(m, c, 10 + k as u64));
        }
        assert_eq!(tally.margin_dips, 2);
        assert_eq!(tally.min_margin_m, Some(0.03));
        let least = tally.least_margin.unwrap();
        assert_eq!(least["stability_margin_m"], 0.03);
        // From the first truth, on the stand; the stand let go a second later.
        assert_eq!(least["time_s"], 3.0);
        assert_eq!(tally.stood_up_s, Some(1.0));
        assert_eq!(least["legs_in_contact"], json!([1, 2, 3]));
    }

    #[test]
    fn a_foot_sliding_over_several_truths_is_one_slip() {
        let mut tally = Tally::default();
        for (k, slips) in [vec![1, 3, 1, 3], vec![3, 1], vec![], vec![1], vec![1, 5]]
            .into_iter()
            .enumerate()
        {
            let mut t = truth_with(0.2, [true; 6], k as u64);
            t.slid_m[0] = if slips.contains(&1) { 0.001 } else { 0.0 };
            t.slips = slips;
            tally.truth(&t);
        }
        // Legs 1 and 3 from the first truth on, leg 1 again after a truth without, then leg 5.
        assert_eq!(tally.slips, 4);
        // The distance is every truth's: leg 1 slid in four of them.
        assert!(
            (tally.slid_m[0] - 0.004).abs() < 1e-15,
            "{:?}",
            tally.slid_m
        );
    }

    #[test]
    fn a_truth_with_a_foot_slid_a_negative_distance_is_refused_naming_the_leg() {
        use hexapod_model::messages::Message;
        let mut t = truth_with(0.2, [true; 6], 1);
        assert!(t.validate().is_ok());
        t.slid_m[2] = -0.001;
        let e = t.validate().unwrap_err().to_string();
        assert!(e.contains("slid_m") && e.contains("leg 3"), "{e}");
        t.slid_m[2] = f64::NAN;
        assert!(t.validate().unwrap_err().to_string().contains("slid_m[2]"));
    }

    #[test]
    fn the_run_configuration_carries_the_clock_and_still_loads() {
        let set = ConfigSet::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config"
        )))
        .unwrap();
        let written = run_config(&set, 125.0, 80, 2.5, 1_234_567, Some("paper")).unwrap();
        let run = ConfigSet::load(&written.dir).unwrap();
        let _ = std::fs::remove_dir_all(&written.dir);
        assert_eq!(run.robot.drives.cycle_hz, 125.0);
        assert_eq!(run.robot.drives.heartbeat_ms, 80);
        assert_eq!(run.sim.time_scale, 2.5);
        assert_eq!(run.sim.time_origin_unix_ns, 1_234_567);
        // The preset survives TOML (the exact truth's infinite friction too).
        assert_eq!(run.sim.truth, TruthConfig::paper());
        let written = run_config(&set, 125.0, 80, 1.0, 0, Some("exact")).unwrap();
        let run = ConfigSet::load(&written.dir).unwrap();
        let _ = std::fs::remove_dir_all(&written.dir);
        assert_eq!(run.sim.truth, TruthConfig::exact());
        assert!(run_config(&set, 125.0, 80, 0.0, 0, None).is_err());
        assert!(run_config(&set, 5.0, 80, 1.0, 0, None).is_err());
        let e = run_config(&set, 125.0, 80, 1.0, 0, Some("perfect")).unwrap_err();
        assert!(e.to_string().contains("--truth perfect"), "{e}");
    }

    #[test]
    fn a_stopped_stack_says_so_and_keeps_its_exit_status_through_context() {
        let up = anyhow::Error::new(StackStopped {
            code: 143,
            reason: "stopped by SIGTERM".into(),
        });
        assert_eq!(up.to_string(), "the stack stopped: stopped by SIGTERM");
        assert_eq!(exit_code_of(&up.context("hexapod up")), Some(143));
        let walk = anyhow::Error::new(WalkEnded {
            code: 2,
            reason: "no headway".into(),
        });
        assert_eq!(exit_code_of(&walk), Some(2));
        assert_eq!(
            exit_code_of(&anyhow::anyhow!("a configuration error")),
            None
        );
    }

    #[test]
    fn the_exit_status_says_how_the_walk_ended() {
        assert!(WalkEnded::of(&json!({"reached_goal": true, "failure": null})).is_none());
        let code = |failure: Value| {
            WalkEnded::of(&json!({"reached_goal": false, "failure": failure}))
                .unwrap()
                .code
        };
        assert_eq!(code(json!("stopped by SIGINT")), 130);
        assert_eq!(code(json!("stopped by SIGTERM")), 143);
        assert_eq!(code(json!("hexapod-servo exited (signal: 9)")), 2);
        assert_eq!(code(Value::Null), 2);
    }

    #[test]
    fn cpu_seconds_count_fields_from_the_last_parenthesis() {
        // A command name with a space and a parenthesis; utime 1234 and stime 567 ticks.
        let stat = "4242 (hexapod (x) y) S 1 4242 4242 0 -1 4194560 1500 0 0 0 1234 567 0 0 20 0 7 0 100 0 0";
        assert_eq!(cpu_seconds_from_stat(stat), Some(18.01));
        assert_eq!(cpu_seconds_from_stat("garbage"), None);
        assert_eq!(cpu_seconds_from_stat("1 (a) S 1 2"), None);
        // Spinning shows up in this process's own figure within a few ticks.
        let spin = Instant::now();
        let mut x = 0u64;
        while process_cpu_s("self").unwrap() < 0.05 && spin.elapsed() < Duration::from_secs(10) {
            for k in 0..100_000u64 {
                x = std::hint::black_box(x.wrapping_add(k));
            }
        }
        assert!(process_cpu_s("self").unwrap() >= 0.05);
    }
}
