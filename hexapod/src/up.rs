//! `hexapod up`: one host's part of a robot's stack, with no simulator. The processes that
//! `config/deploy.toml` gives this host's role, supervised as in `hexapod sim` (the perception
//! and the planner restarted, the servo's exit ending the run), and the robot's hub where the
//! role runs it; the other hosts join it with `--connect`.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Args;
use hexapod_model::config::ConfigSet;
use hexapod_node::hub::HubArgs;
use hexapod_node::process::TransportChoice;
use hexapod_node::supervise::Supervisor;

use crate::deploy::DeployConfig;
use crate::launch::{stack_members, Signals, Stack, StackStopped};

#[derive(Debug, Args)]
pub struct UpArgs {
    /// This host's role in deploy.toml [default: its default_role].
    #[arg(long)]
    pub role: Option<String>,
    /// The robot's hub, for a role that runs none (e.g. tls/192.168.1.10:7447).
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Option<String>,
    /// Mutual TLS with this directory's certificates (`hexapod certs init`): the hub's and
    /// every process's own.
    #[arg(long, env = "HEXAPOD_CERTS", value_name = "DIR")]
    pub certs: Option<PathBuf>,
    /// Robot id in the key expressions [default: robot.toml's id].
    #[arg(long)]
    pub robot_id: Option<String>,
    /// The servo's CAN transport: robot.toml's SocketCAN interfaces, or the Zenoh virtual bus
    /// toward a `hexapod-sim` standing in for the drives.
    #[arg(long, value_enum, default_value = "socketcan")]
    pub can: TransportChoice,
    /// SCHED_FIFO priority of the servo's control thread (1-99; 0: normal scheduling), where
    /// permitted (the servo says when it is not).
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(i32).range(0..=99))]
    pub rt_priority: i32,
    /// Where the robot stands, X,Y,YAW (metres, metres, degrees), the servo's odometry origin.
    #[arg(long, allow_hyphen_values = true, default_value = "0,0,0")]
    pub start: String,
    #[command(flatten)]
    pub hub: HubArgs,
}

/// Where the role's processes find the hub: its own endpoint, an unspecified address
/// (`0.0.0.0`, listening on every interface) reached at loopback.
fn local_endpoint(endpoint: &str) -> String {
    match endpoint.split_once("/0.0.0.0:") {
        Some((proto, rest)) => format!("{proto}/127.0.0.1:{rest}"),
        None => endpoint.to_string(),
    }
}

/// Run this host's role until SIGINT, SIGTERM or the servo's exit.
pub fn run(set: &ConfigSet, args: &UpArgs) -> Result<()> {
    let deploy = DeployConfig::load(&set.deploy_path)?;
    let role_name = args.role.clone().unwrap_or(deploy.default_role.clone());
    let role = deploy.role(&role_name, &set.deploy_path)?.clone();
    let robot_id = args.robot_id.clone().unwrap_or(set.robot.id.clone());
    hexapod_model::keys::Keys::new(&robot_id)?;
    match (role.hub, args.connect.is_none()) {
        (true, false) => {
            bail!("role {role_name} runs the robot's hub: --connect is for the roles that join one")
        }
        (false, true) => {
            bail!("role {role_name} runs no hub: give the robot's with --connect tls/ADDRESS:PORT")
        }
        _ => {}
    }
    crate::runtime()?.block_on(async {
        let mut signals = Signals::new()?;
        let hub = if role.hub {
            let hub_args = HubArgs {
                robot_id: Some(robot_id.clone()),
                certs: args.hub.certs.clone().or(args.certs.clone()),
                ..args.hub.clone()
            };
            Some(hub_args.open(&set.dir).await?)
        } else {
            None
        };
        let endpoint = match &hub {
            Some(hub) => local_endpoint(hub.endpoint()),
            None => args.connect.clone().unwrap_or_default(),
        };
        let binaries = role.binaries();
        let transport = match args.can {
            TransportChoice::Socketcan => "socketcan",
            TransportChoice::Virtual => "virtual",
        };
        let owned = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let mut stack = Stack {
            label: "up",
            supervisor: Supervisor::new(stack_members(&binaries)),
            members: Vec::new(),
            commands: vec![
                (
                    "hexapod-servo",
                    match args.rt_priority {
                        0 => owned(&["--transport", transport, "--start", &args.start]),
                        p => owned(&[
                            "--transport",
                            transport,
                            "--start",
                            &args.start,
                            "--rt-priority",
                            &p.to_string(),
                        ]),
                    },
                ),
                // A robot brought up stands until an operator gives it somewhere to go.
                ("hexapod-planner", owned(&["--await-goal"])),
            ],
            config_dir: set.dir.to_str().context("config dir path")?.to_string(),
            endpoint: endpoint.clone(),
            robot_id: robot_id.clone(),
            certs_dir: args.certs.clone(),
            began: Instant::now(),
        };
        eprintln!(
            "up: role {role_name} ({}{}) of robot {robot_id}, {} {endpoint}{}",
            if role.hub { "hub, " } else { "" },
            role.processes.join(", "),
            if role.hub { "hub on" } else { "joining" },
            args.certs
                .as_ref()
                .map(|d| format!("; certificates from {}", d.display()))
                .unwrap_or_default()
        );
        let started = stack.supervisor.start();
        let mut ended = stack.act(started);
        let mut signalled = None;
        while ended.is_none() {
            tokio::select! {
                _ = tokio::time::sleep(Duration::from_millis(100)) => {}
                signal = signals.recv() => {
                    signalled = Some(signal);
                    break;
                }
            }
            ended = stack.poll();
        }
        let reason = match (signalled, &ended) {
            (Some(signal), _) => format!("stopped by {signal}"),
            (None, Some(reason)) => reason.clone(),
            (None, None) => "ended".into(),
        };
        // The drives react by themselves to a lost servo: nothing here to wait for.
        stack.stop(&reason, Duration::ZERO).await;
        drop(hub);
        eprintln!("up: {reason}");
        let code = match signalled {
            Some("SIGINT") => 130,
            Some(_) => 143,
            None => 2,
        };
        Err(StackStopped { code, reason }.into())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hub_on_every_interface_is_reached_at_loopback() {
        assert_eq!(local_endpoint("tls/0.0.0.0:7447"), "tls/127.0.0.1:7447");
        assert_eq!(local_endpoint("tcp/10.0.0.1:7447"), "tcp/10.0.0.1:7447");
    }
}
