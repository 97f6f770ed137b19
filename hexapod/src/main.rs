//! The `hexapod` command: the launcher (`hexapod sim`) and the user tools: configuration checks,
//! kinematics, terrain, offline mapping and planning, record, replay, monitor, echo and plots.

mod deploy;
mod launch;
mod live;
mod mapping;
mod monitor;
mod operator;
mod planning;
mod plot;
mod recording;
mod suite;
mod up;
mod view;

use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use hexapod_model::config::{self, ConfigArgs, ConfigSet, RobotConfig};
use hexapod_model::messages::OperatorVerb;
use hexapod_model::{LegId, RobotModel};
use nalgebra::Vector3;
use serde_json::json;

/// The runtime of the tools that talk over Zenoh: two worker threads (the machine's cores).
fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

#[derive(Debug, Parser)]
#[command(
    name = "hexapod",
    version,
    about = "Six-legged robot stack: tools and launcher"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Configuration files.
    Config {
        #[command(subcommand)]
        command: ConfigCommand,
    },
    /// Terrain files: generate and inspect ESRI ASCII grids (x forward, y left, z up, metres).
    Terrain {
        #[command(subcommand)]
        command: TerrainCommand,
    },
    /// Offline mapping: run the simulated depth camera along a path over a terrain, build the
    /// elevation map, write it, and print its errors against the true terrain as JSON.
    Map {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        args: mapping::MapArgs,
    },
    /// Plan one step offline from a robot state over a terrain; write the plan as JSON and
    /// print a summary (or why there is no plan).
    Plan {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        args: planning::PlanArgs,
    },
    /// The whole stack walking: the simulated robot, servo, perception and planner as separate
    /// processes over Zenoh on loopback; progress on stderr, the report as JSON on stdout.
    /// Exits non-zero unless the goal was reached.
    Sim {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        args: launch::SimArgs,
    },
    /// The whole stack walking many seeded terrains (stairs, obstacles, rough hills, slopes,
    /// mixtures, ground hidden behind a ridge), one `hexapod sim` after another: a progress bar,
    /// then a table and DIR/summary.json with the success rate, each failure cause counted and
    /// every run's figures. Each terrain is written out (.asc) to be walked again alone. Exits
    /// non-zero unless every run reached its goal with nothing violated.
    Suite {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        args: suite::SuiteArgs,
    },
    /// Leg kinematics of the configured robot.
    ///
    /// Legs are numbered 1-6 counter-clockwise seen from above, from the left front leg:
    /// 1 left front, 2 left middle, 3 left rear, 4 right rear, 5 right middle, 6 right front.
    Kin {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(subcommand)]
        command: KinCommand,
    },
    /// Record samples into an MCAP file (openable in Foxglove) until SIGINT or SIGTERM.
    Record {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        args: recording::RecordArgs,
    },
    /// PNG figures of a recorded walk like the paper's: body COG (Figs. 9, 10), legs in side
    /// view over the terrain, screw lengths with bounds (Fig. 12), stability margin (Fig. 13).
    Plot {
        #[command(flatten)]
        config: ConfigArgs,
        /// The recording (from `hexapod record` or `hexapod sim --record`).
        recording: std::path::PathBuf,
        /// Directory for the figures.
        #[arg(short = 'o', long = "out")]
        out: std::path::PathBuf,
    },
    /// Publish a recording's samples again with their original timing.
    Replay {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        args: recording::ReplayArgs,
    },
    /// A live table of key expressions: publisher liveliness, rate, bandwidth, last sequence
    /// number, age and sequence gaps.
    Monitor {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        args: live::MonitorArgs,
    },
    /// A robot live in Foxglove: Foxglove's WebSocket server with the bulk data (depth image,
    /// maps) and the views of the robot, its support polygon and margin, plan, footholds and
    /// terrain profiles. In Foxglove: Open connection, ws://HOST:PORT.
    View {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        args: view::ViewArgs,
    },
    /// Print the messages on a key expression, decoded and validated, as JSON lines.
    Echo {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        args: live::EchoArgs,
    },
    /// One host's part of a robot's stack, no simulator: the processes config/deploy.toml
    /// gives its role (--role), supervised, and the robot's hub where the role runs it. Runs
    /// until SIGINT or SIGTERM (exit 130 or 143), or 2 when the servo's exit ends it.
    Up {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        args: up::UpArgs,
    },
    /// Installing a robot's hosts.
    Deploy {
        #[command(subcommand)]
        command: DeployCommand,
    },
    /// Certificates for Zenoh's mutual TLS.
    Certs {
        #[command(subcommand)]
        command: CertsCommand,
    },
    /// Operator: walk to a new goal from the next step; waits for the servo's acknowledgement.
    Goal {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        args: operator::GoalArgs,
    },
    /// Operator: finish the step under way and hold on six feet.
    Pause {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        args: operator::OperatorArgs,
    },
    /// Operator: walk on after a pause.
    Resume {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        args: operator::OperatorArgs,
    },
    /// Operator: quick-stop every drive within a control cycle of the servo's receipt.
    Stop {
        #[command(flatten)]
        config: ConfigArgs,
        #[command(flatten)]
        args: operator::OperatorArgs,
    },
}

#[derive(Debug, Subcommand)]
enum DeployCommand {
    /// Write a systemd unit `hexapod-<role>.service` for each role of deploy.toml (or those
    /// named) into DIR, each running `hexapod up --role ROLE` as installed; checked with
    /// `systemd-analyze verify` where it exists.
    Systemd {
        #[command(flatten)]
        config: ConfigArgs,
        /// The directory to write.
        #[arg(long)]
        out: std::path::PathBuf,
        /// Only these roles. Repeatable.
        #[arg(long = "role")]
        roles: Vec<String>,
        /// The installed `hexapod` binary.
        #[arg(long, default_value = "/usr/local/bin/hexapod")]
        exe: std::path::PathBuf,
        /// The installed configuration directory.
        #[arg(long, default_value = "/etc/hexapod")]
        installed_config_dir: std::path::PathBuf,
        /// The installed certificates [default: none, plain TCP].
        #[arg(long)]
        certs: Option<std::path::PathBuf>,
        /// The robot's hub, for the roles that run none (e.g. tls/10.0.0.1:7447).
        #[arg(long)]
        connect: Option<String>,
        /// The hub's endpoints, for the roles that run it. Repeatable.
        #[arg(long = "hub-listen")]
        hub_listen: Vec<String>,
    },
}

#[derive(Debug, Subcommand)]
enum CertsCommand {
    /// Make a robot's certificate authority and a certificate and key for each identity (hub,
    /// planner, servo, perception, sim, operator, recorder) in DIR: `ca.pem`, `<identity>.pem`,
    /// `<identity>.key` (mode 0600), and `ca.key`, which belongs off the robot. Overwrites
    /// nothing.
    Init {
        /// The directory to write.
        dir: std::path::PathBuf,
        /// The robot's id (in the authority's name).
        #[arg(long)]
        robot: String,
        /// An address or host name the hub is reached at from other hosts, named in its
        /// certificate besides 127.0.0.1 and localhost (where the robot's own processes reach
        /// it). Repeatable.
        #[arg(long = "host")]
        hosts: Vec<String>,
        /// Days the certificates are valid.
        #[arg(long, default_value_t = 365)]
        days: u32,
    },
}

#[derive(Debug, Subcommand)]
enum ConfigCommand {
    /// Load and validate every file; print `ok` or every error with file, line and key.
    Check {
        #[command(flatten)]
        config: ConfigArgs,
    },
}

#[derive(Debug, Subcommand)]
enum TerrainCommand {
    /// Generate a terrain (seeded, deterministic) and write it as an .asc file.
    Gen {
        /// flat, stairs, obstacles, rough or slope.
        kind: String,
        #[arg(short = 'o', long = "out")]
        out: std::path::PathBuf,
        #[command(flatten)]
        params: TerrainParams,
    },
    /// Print a terrain file's size, extent and height range as JSON.
    Info { file: std::path::PathBuf },
}

/// Generator parameters; the defaults are `GeneratorParams::default()`'s (a test holds them
/// equal): 8 m x 3 m at 0.01 m, the feature from x = 2 m.
#[derive(Debug, clap::Args)]
struct TerrainParams {
    #[arg(long, default_value_t = 8.0)]
    length_m: f64,
    #[arg(long, default_value_t = 3.0)]
    width_m: f64,
    #[arg(long, default_value_t = 0.01)]
    cell_m: f64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Where the feature starts along x.
    #[arg(long, default_value_t = 2.0)]
    start_m: f64,
    /// Stairs riser height.
    #[arg(long, default_value_t = 0.15)]
    rise_m: f64,
    /// Stairs tread depth.
    #[arg(long, default_value_t = 0.35)]
    tread_m: f64,
    /// Steps up (and as many down).
    #[arg(long, default_value_t = 4)]
    steps: usize,
    /// Stairs landing length.
    #[arg(long, default_value_t = 1.0)]
    landing_m: f64,
    /// Obstacle heights.
    #[arg(long, default_value_t = 0.1)]
    min_height_m: f64,
    #[arg(long, default_value_t = 0.2)]
    max_height_m: f64,
    /// Obstacle clusters.
    #[arg(long, default_value_t = 6)]
    clusters: usize,
    /// Rough terrain amplitude.
    #[arg(long, default_value_t = 0.05)]
    amplitude_m: f64,
    /// Slope angle.
    #[arg(long, default_value_t = 10.0)]
    angle_deg: f64,
}

impl TerrainParams {
    /// The library's parameters; the library validates them.
    fn generator_params(&self) -> hexapod_terrain::GeneratorParams {
        hexapod_terrain::GeneratorParams {
            length_m: self.length_m,
            width_m: self.width_m,
            cell_m: self.cell_m,
            seed: self.seed,
            start_m: self.start_m,
            rise_m: self.rise_m,
            tread_m: self.tread_m,
            steps: self.steps,
            landing_m: self.landing_m,
            min_height_m: self.min_height_m,
            max_height_m: self.max_height_m,
            clusters: self.clusters,
            amplitude_m: self.amplitude_m,
            angle_deg: self.angle_deg,
        }
    }
}

/// Read an .asc terrain file within `limits`, naming the file and line of any problem.
pub(crate) fn read_terrain(
    path: &std::path::Path,
    limits: &hexapod_terrain::AscLimits,
) -> Result<hexapod_terrain::HeightField> {
    Ok(hexapod_terrain::read_asc_file(path, limits)?)
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Frame {
    /// The leg frame at the hip.
    Leg,
    /// The body frame at the body centre.
    Body,
}

const LEG_HELP: &str = "Leg number 1-6: 1 left front, 2 left middle, 3 left rear, 4 right rear, 5 right middle, 6 right front";

#[derive(Debug, Subcommand)]
enum KinCommand {
    /// Inverse kinematics: foot position -> screw lengths, bounds, WS_convex membership, margin.
    Ik {
        #[arg(long, help = LEG_HELP)]
        leg: u8,
        /// Foot position X,Y,Z in metres.
        #[arg(long, value_parser = parse_vector, allow_hyphen_values = true)]
        foot: Vector3<f64>,
        #[arg(long, value_enum, default_value = "leg")]
        frame: Frame,
    },
    /// Forward kinematics: screw lengths -> foot position.
    Fk {
        #[arg(long, help = LEG_HELP)]
        leg: u8,
        /// Screw lengths L1,L2,L3 in metres.
        #[arg(long, value_parser = parse_vector)]
        screws: Vector3<f64>,
        #[arg(long, value_enum, default_value = "leg")]
        frame: Frame,
    },
    /// Each leg's RCMKM foot position (body frame) and its kinematic margin.
    Rcmkm,
}

fn parse_vector(text: &str) -> Result<Vector3<f64>, String> {
    hexapod_node::process::parse_numbers::<3>(text, "X,Y,Z").map(Vector3::from)
}

fn leg_id(number: u8) -> Result<LegId> {
    LegId::new(number).with_context(|| format!("leg {number} does not exist: legs are 1-6"))
}

/// The figures of a recording, with the configured screw bounds and D_stab.
pub(crate) fn plot_recording(
    set: &ConfigSet,
    recording: &std::path::Path,
    out: &std::path::Path,
) -> Result<Vec<std::path::PathBuf>> {
    let bytes = hexapod_recording::record::read_file(recording)?;
    let samples = hexapod_recording::record::read_samples(&bytes, recording)?;
    let (series, map) = hexapod_recording::series::series_of(&samples)?;
    plot::plot(
        &series,
        map.as_ref(),
        (set.robot.leg.screw_min_m, set.robot.leg.screw_max_m),
        set.planner.program.stability_margin_m,
        out,
    )
}

fn load_model(args: &ConfigArgs) -> Result<RobotModel> {
    let path = args.config_dir.join(config::ROBOT_FILE);
    let robot: RobotConfig = config::load_file(&path).map_err(anyhow::Error::new)?;
    RobotModel::from_config(&robot).with_context(|| format!("robot model of {}", path.display()))
}

fn round(v: f64) -> f64 {
    (v * 1e9).round() / 1e9
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Config {
            command: ConfigCommand::Check { config },
        } => {
            let set = ConfigSet::load(&config.config_dir).map_err(anyhow::Error::new)?;
            RobotModel::from_config(&set.robot).context("robot model")?;
            let zenoh = hexapod_node::SessionArgs {
                zenoh_config: Some(set.zenoh_path.clone()),
                ..Default::default()
            };
            zenoh.zenoh_config(&set.dir)?;
            println!("ok");
        }
        Command::Terrain { command } => match command {
            TerrainCommand::Gen { kind, out, params } => {
                let generator =
                    hexapod_terrain::Generator::from_name(&kind).with_context(|| {
                        format!(
                            "unknown terrain `{kind}`: use one of {}",
                            hexapod_terrain::Generator::NAMES.join(", ")
                        )
                    })?;
                let terrain = params.generator_params().generate(generator)?;
                std::fs::write(&out, terrain.to_asc())
                    .with_context(|| format!("cannot write {}", out.display()))?;
                eprintln!(
                    "wrote {} ({} x {} cells)",
                    out.display(),
                    terrain.cols(),
                    terrain.rows()
                );
            }
            TerrainCommand::Info { file } => {
                let t = read_terrain(&file, &hexapod_terrain::AscLimits::default())?;
                let (x0, x1, y0, y1) = t.extent_m();
                let known: Vec<f64> = t
                    .heights_m()
                    .iter()
                    .copied()
                    .filter(|h| !h.is_nan())
                    .collect();
                let (lo, hi) = t.height_range_m().unwrap_or((f64::NAN, f64::NAN));
                let mean = known.iter().sum::<f64>() / known.len().max(1) as f64;
                println!(
                    "{}",
                    json!({
                        "ncols": t.cols(),
                        "nrows": t.rows(),
                        "cell_m": t.cell_m(),
                        "x_m": [x0, x1],
                        "y_m": [y0, y1],
                        "z_min_m": lo,
                        "z_max_m": hi,
                        "z_mean_m": mean,
                        "nodata_cells": t.heights_m().len() - known.len(),
                    })
                );
            }
        },
        Command::Map { config, args } => {
            let set = ConfigSet::load(&config.config_dir).map_err(anyhow::Error::new)?;
            let terrain = read_terrain(
                &args.terrain,
                &hexapod_terrain::AscLimits::configured(set.sim.terrain.max_cells),
            )?;
            let report = mapping::run(&set, &terrain, &args)?;
            println!("{report}");
        }
        Command::Plan { config, args } => {
            let set = ConfigSet::load(&config.config_dir).map_err(anyhow::Error::new)?;
            let report = planning::run(&set, &args)?;
            println!("{report}");
        }
        Command::Sim { config, args } => {
            let set = ConfigSet::load(&config.config_dir).map_err(anyhow::Error::new)?;
            let report = launch::run(&set, &args)?;
            println!("{}", serde_json::to_string_pretty(&report)?);
            if let Some(ended) = launch::WalkEnded::of(&report) {
                return Err(ended.into());
            }
        }
        Command::Suite { config, args } => {
            let set = ConfigSet::load(&config.config_dir).map_err(anyhow::Error::new)?;
            let summary = suite::run(&set, &config.config_dir, &args)?;
            let successes = summary["totals"]["successes"].as_u64().unwrap_or(0);
            let count = summary["totals"]["count"].as_u64().unwrap_or(0);
            if successes < count {
                return Err(launch::WalkEnded {
                    code: 2,
                    reason: format!("{} of {count} runs failed", count - successes),
                }
                .into());
            }
        }
        Command::Deploy {
            command:
                DeployCommand::Systemd {
                    config,
                    out,
                    roles,
                    exe,
                    installed_config_dir,
                    certs,
                    connect,
                    hub_listen,
                },
        } => {
            let path = config.config_dir.join(config::DEPLOY_FILE);
            let deploy = deploy::DeployConfig::load(&path)?;
            let install = deploy::Install {
                exe,
                config_dir: installed_config_dir,
                certs,
                connect,
                hub_listen,
            };
            let names: Vec<String> = if roles.is_empty() {
                deploy.roles.keys().cloned().collect()
            } else {
                roles
            };
            std::fs::create_dir_all(&out)
                .with_context(|| format!("{}: cannot create", out.display()))?;
            for name in names {
                let role = deploy.role(&name, &path)?;
                let unit = deploy::systemd_unit(&name, role, &install)
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
                let file = out.join(format!("hexapod-{name}.service"));
                std::fs::write(&file, unit)
                    .with_context(|| format!("{}: cannot write", file.display()))?;
                println!("{}", file.display());
            }
        }
        Command::Up { config, args } => {
            let set = ConfigSet::load(&config.config_dir).map_err(anyhow::Error::new)?;
            up::run(&set, &args)?;
        }
        Command::Record { config, args } => {
            // The robot drawn in the recording's scene, when the configuration loads.
            let views = ConfigSet::load(&config.config_dir)
                .ok()
                .and_then(|set| hexapod_recording::views::Views::from_set(&set).ok())
                .unwrap_or_default();
            recording::record(&config.config_dir, views, &args)?;
        }
        Command::Plot {
            config,
            recording,
            out,
        } => {
            let set = ConfigSet::load(&config.config_dir).map_err(anyhow::Error::new)?;
            for path in plot_recording(&set, &recording, &out)? {
                println!("{}", path.display());
            }
        }
        Command::Replay { config, args } => recording::replay(&config.config_dir, &args)?,
        Command::Monitor { config, args } => live::monitor(&config.config_dir, &args)?,
        Command::Echo { config, args } => live::echo(&config.config_dir, &args)?,
        Command::View { config, args } => view::view(&config.config_dir, &args)?,
        Command::Certs {
            command:
                CertsCommand::Init {
                    dir,
                    robot,
                    hosts,
                    days,
                },
        } => {
            hexapod_model::keys::Keys::new(&robot)?;
            let mut hosts = hosts;
            for local in ["localhost", "127.0.0.1"] {
                if !hosts.iter().any(|h| h == local) {
                    hosts.insert(0, local.to_string());
                }
            }
            let set = hexapod_node::certs::issue(&robot, &hosts, days)?;
            for path in set.write(&dir)? {
                println!("{}", path.display());
            }
            eprintln!(
                "certificates of robot {robot} in {} (the hub's for {}); keep ca.key off the robot",
                dir.display(),
                hosts.join(", ")
            );
        }
        Command::Goal { config, args } => operator::goal(&config.config_dir, &args)?,
        Command::Pause { config, args } => {
            operator::command(&config.config_dir, OperatorVerb::Pause, &args)?
        }
        Command::Resume { config, args } => {
            operator::command(&config.config_dir, OperatorVerb::Resume, &args)?
        }
        Command::Stop { config, args } => {
            operator::command(&config.config_dir, OperatorVerb::Stop, &args)?
        }
        Command::Kin { config, command } => {
            let model = load_model(&config)?;
            let output = match command {
                KinCommand::Ik { leg, foot, frame } => {
                    let leg = leg_id(leg)?;
                    let foot_leg = match frame {
                        Frame::Leg => foot,
                        Frame::Body => model.hip(leg).body_to_leg(&foot),
                    };
                    let screws = model.screws_from_leg(&foot_leg)?;
                    json!({
                        "screws_m": screws.map(round),
                        "in_bounds": model.leg.screws_in_bounds(&screws),
                        "in_convex_workspace": model.workspace.contains(&foot_leg),
                        "margin_m": round(model.kinematic_margin_m(&foot_leg)),
                    })
                }
                KinCommand::Fk { leg, screws, frame } => {
                    let leg = leg_id(leg)?;
                    let screws: [f64; 3] = screws.into();
                    let foot_leg = model.foot_leg_from_screws(&screws)?;
                    let foot = match frame {
                        Frame::Leg => foot_leg,
                        Frame::Body => model.hip(leg).leg_to_body(&foot_leg),
                    };
                    if !model.leg.screws_in_bounds(&screws) {
                        eprintln!("warning: screws {screws:?} are outside their bounds");
                    }
                    json!({ "foot_m": [round(foot.x), round(foot.y), round(foot.z)] })
                }
                KinCommand::Rcmkm => {
                    let legs: Vec<_> = LegId::all()
                        .map(|leg| {
                            let f = model.rcmkm_body_m(leg);
                            json!({
                                "leg": leg.number(),
                                "foot_m": [round(f.x), round(f.y), round(f.z)],
                                "margin_m": round(model.rcmkm_margin_m),
                            })
                        })
                        .collect();
                    json!({ "legs": legs })
                }
            };
            println!("{output}");
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // Configuration errors are already one `file:line: key: message` per line.
            if e.downcast_ref::<config::ConfigErrors>().is_some() {
                eprintln!("{e}");
            } else {
                eprintln!("error: {e:#}");
            }
            match launch::exit_code_of(&e) {
                Some(code) => ExitCode::from(code),
                None => ExitCode::FAILURE,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn terrain_gen_defaults_are_the_generators_defaults() {
        let cli = Cli::parse_from(["hexapod", "terrain", "gen", "flat", "-o", "x.asc"]);
        let Command::Terrain {
            command: TerrainCommand::Gen { params, .. },
        } = cli.command
        else {
            panic!("parsed as {cli:?}");
        };
        assert_eq!(
            params.generator_params(),
            hexapod_terrain::GeneratorParams::default()
        );
    }
}
