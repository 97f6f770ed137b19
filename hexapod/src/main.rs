//! The `hexapod` command: configuration checks and kinematics tools (more tools arrive with the
//! stack: sim, record, replay, monitor, plot, bench).

use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use hexapod_model::config::{self, ConfigArgs, ConfigSet, RobotConfig};
use hexapod_model::{LegId, RobotModel};
use nalgebra::Vector3;
use serde_json::json;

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
}

#[derive(Debug, Subcommand)]
enum ConfigCommand {
    /// Load and validate every file; print `ok` or every error with file, line and key.
    Check {
        #[command(flatten)]
        config: ConfigArgs,
    },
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
    let parts: Vec<&str> = text.split(',').collect();
    if parts.len() != 3 {
        return Err(format!(
            "expected three comma-separated numbers, got `{text}`"
        ));
    }
    let mut v = Vector3::zeros();
    for (i, p) in parts.iter().enumerate() {
        v[i] = p
            .trim()
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("`{p}` is not a finite number"))?;
    }
    Ok(v)
}

fn leg_id(number: u8) -> Result<LegId> {
    LegId::new(number).with_context(|| format!("leg {number} does not exist: legs are 1-6"))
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
            ExitCode::FAILURE
        }
    }
}
