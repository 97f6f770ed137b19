//! Which of the stack's processes each host runs (`config/deploy.toml`): a robot's roles, such
//! as `robot` (the hub, the servo beside its CAN buses, the perception beside its camera) and
//! `compute` (the planner, on another machine). Pure: the file's text in, a role's members out.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use hexapod_model::keys::Process;
use serde::Deserialize;

/// The processes a role may run: the stack's own. The simulated hardware (`hexapod-sim`) is
/// not one: on a robot it is the robot.
pub const DEPLOYABLE: [Process; 3] = [Process::Servo, Process::Perception, Process::Planner];

/// One host's part of the stack.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Role {
    /// Whether this host runs the robot's hub (every other host connects to it).
    #[serde(default)]
    pub hub: bool,
    /// The processes, by name (`servo`, `perception`, `planner`).
    pub processes: Vec<String>,
}

impl Role {
    /// The processes' binaries (`hexapod-servo`, ...), in the file's order.
    pub fn binaries(&self) -> Vec<&'static str> {
        self.processes
            .iter()
            .filter_map(|p| DEPLOYABLE.iter().find(|d| d.name() == p))
            .map(|p| binary_of(*p))
            .collect()
    }
}

/// The binary of a deployable process.
pub fn binary_of(process: Process) -> &'static str {
    match process {
        Process::Servo => "hexapod-servo",
        Process::Perception => "hexapod-perception",
        Process::Planner => "hexapod-planner",
        _ => "hexapod-sim",
    }
}

/// The roles of a robot's hosts.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeployConfig {
    /// The role of `hexapod up` without --role.
    pub default_role: String,
    pub roles: BTreeMap<String, Role>,
}

/// What is wrong with a deployment file, or with the role asked of it.
#[derive(Debug, thiserror::Error)]
pub enum DeployError {
    #[error("{path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: role `{role}`: {message}")]
    Role {
        path: PathBuf,
        role: String,
        message: String,
    },
    #[error("{path}: no role `{role}` (the roles are {known})")]
    UnknownRole {
        path: PathBuf,
        role: String,
        known: String,
    },
}

impl DeployConfig {
    /// Read and check `path`.
    pub fn load(path: &Path) -> Result<Self, DeployError> {
        let text = std::fs::read_to_string(path).map_err(|source| DeployError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parse and check the text of `path`: every process deployable and in one role at most
    /// once, every role running something, at most one hub among them all being chosen by
    /// the host.
    pub fn parse(text: &str, path: &Path) -> Result<Self, DeployError> {
        let config: Self = toml::from_str(text).map_err(|e| DeployError::Parse {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        for (name, role) in &config.roles {
            let role_error = |message: String| DeployError::Role {
                path: path.to_owned(),
                role: name.clone(),
                message,
            };
            if !hexapod_model::keys::is_valid_chunk(name) {
                return Err(role_error("use letters, digits, `_` or `-`".into()));
            }
            if role.processes.is_empty() && !role.hub {
                return Err(role_error("runs neither the hub nor a process".into()));
            }
            for (i, process) in role.processes.iter().enumerate() {
                if !DEPLOYABLE.iter().any(|d| d.name() == process) {
                    return Err(role_error(format!(
                        "`{process}` is not a process of the stack (one of {})",
                        deployable_names()
                    )));
                }
                if role.processes[..i].contains(process) {
                    return Err(role_error(format!("`{process}` is listed twice")));
                }
            }
        }
        config.role(&config.default_role, path)?;
        Ok(config)
    }

    /// The role `name`.
    pub fn role(&self, name: &str, path: &Path) -> Result<&Role, DeployError> {
        self.roles
            .get(name)
            .ok_or_else(|| DeployError::UnknownRole {
                path: path.to_owned(),
                role: name.to_owned(),
                known: self.roles.keys().cloned().collect::<Vec<_>>().join(", "),
            })
    }
}

/// Where a host's installation puts things, for its systemd units.
#[derive(Debug, Clone)]
pub struct Install {
    /// The `hexapod` binary (the process binaries beside it).
    pub exe: PathBuf,
    pub config_dir: PathBuf,
    /// The host's certificates (`hexapod certs init`); none: plain TCP.
    pub certs: Option<PathBuf>,
    /// The robot's hub, for the roles that run none.
    pub connect: Option<String>,
    /// The hub's endpoints, for the roles that run it [default: hub.json5's].
    pub hub_listen: Vec<String>,
}

/// The systemd unit (`hexapod-<role>.service`) that runs `hexapod up --role NAME` on a host.
/// systemd signals the launcher alone (`KillMode=mixed`), which stops its processes in order,
/// the servo first; whatever is left when `TimeoutStopSec` runs out is killed. SIGTERM's exit
/// (143) is a clean stop. A role with the servo is not restarted: a servo lost has quick-stopped
/// its drives, and bringing them up again is an operator's decision; the others are.
pub fn systemd_unit(name: &str, role: &Role, install: &Install) -> Result<String, String> {
    let quote = |p: &Path| p.display().to_string();
    let mut command = vec![
        quote(&install.exe),
        "up".into(),
        "--role".into(),
        name.into(),
        "--config-dir".into(),
        quote(&install.config_dir),
    ];
    match (&install.connect, role.hub) {
        (Some(endpoint), false) => command.extend(["--connect".into(), endpoint.clone()]),
        (None, false) => return Err(format!("role {name} runs no hub: give --connect")),
        (_, true) => {
            for endpoint in &install.hub_listen {
                command.extend(["--hub-listen".into(), endpoint.clone()]);
            }
        }
    }
    if let Some(certs) = &install.certs {
        command.extend(["--certs".into(), quote(certs)]);
    }
    if let Some(bad) = command
        .iter()
        .find(|a| a.chars().any(|c| c.is_whitespace() || c == '"'))
    {
        return Err(format!(
            "`{bad}`: no spaces or quotes in the unit's command line"
        ));
    }
    let servo = role.processes.iter().any(|p| p == Process::Servo.name());
    let restart = if servo { "no" } else { "on-failure" };
    Ok(format!(
        "# Written by `hexapod deploy systemd`: role {name} ({}) of config/deploy.toml.
[Unit]
Description=hexapod: role {name} ({})
After=network-online.target
Wants=network-online.target

[Service]
Type=exec
ExecStart={}
KillMode=mixed
KillSignal=SIGTERM
TimeoutStopSec=20
SuccessExitStatus=130 143
Restart={restart}
RestartSec=2
Environment=RUST_LOG=info

[Install]
WantedBy=multi-user.target
",
        role_summary(role),
        role_summary(role),
        command.join(" ")
    ))
}

fn role_summary(role: &Role) -> String {
    let mut parts: Vec<&str> = role.hub.then_some("hub").into_iter().collect();
    parts.extend(role.processes.iter().map(String::as_str));
    parts.join(", ")
}

fn deployable_names() -> String {
    DEPLOYABLE.map(Process::name).join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> DeployConfig {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/deploy.toml");
        DeployConfig::load(&path).unwrap()
    }

    #[test]
    fn the_shipped_roles_split_the_stack_between_the_robot_and_a_computer() {
        let deploy = shipped();
        let here = Path::new("deploy.toml");
        let robot = deploy.role("robot", here).unwrap();
        let compute = deploy.role("compute", here).unwrap();
        assert!(robot.hub && !compute.hub);
        assert_eq!(robot.binaries(), ["hexapod-servo", "hexapod-perception"]);
        assert_eq!(compute.binaries(), ["hexapod-planner"]);
        // One host: everything, the hub too; it is the default.
        let all = deploy.role(&deploy.default_role, here).unwrap();
        assert!(all.hub);
        let mut every = all.binaries();
        every.sort();
        assert_eq!(
            every,
            ["hexapod-perception", "hexapod-planner", "hexapod-servo"]
        );
    }

    #[test]
    fn each_role_gets_a_unit_that_stops_through_the_launcher() {
        let deploy = shipped();
        let here = Path::new("deploy.toml");
        let install = Install {
            exe: "/usr/local/bin/hexapod".into(),
            config_dir: "/etc/hexapod".into(),
            certs: Some("/etc/hexapod/certs".into()),
            connect: Some("tls/10.0.0.1:7447".into()),
            hub_listen: vec!["tls/0.0.0.0:7447".into()],
        };
        let robot = systemd_unit("robot", deploy.role("robot", here).unwrap(), &install).unwrap();
        assert!(
            robot.contains(
                "ExecStart=/usr/local/bin/hexapod up --role robot --config-dir /etc/hexapod \
             --hub-listen tls/0.0.0.0:7447 --certs /etc/hexapod/certs\n"
            ),
            "{robot}"
        );
        assert!(
            robot.contains("KillMode=mixed") && robot.contains("Restart=no"),
            "{robot}"
        );
        let compute =
            systemd_unit("compute", deploy.role("compute", here).unwrap(), &install).unwrap();
        assert!(compute.contains("--connect tls/10.0.0.1:7447"), "{compute}");
        assert!(!compute.contains("--hub-listen"), "{compute}");
        assert!(compute.contains("Restart=on-failure"), "{compute}");
        let alone = Install {
            connect: None,
            ..install.clone()
        };
        let e = systemd_unit("compute", deploy.role("compute", here).unwrap(), &alone);
        assert!(e.unwrap_err().contains("--connect"));
        let spaced = Install {
            config_dir: "/etc/my hexapod".into(),
            ..install
        };
        let e = systemd_unit("robot", deploy.role("robot", here).unwrap(), &spaced);
        assert!(e.unwrap_err().contains("my hexapod"));
    }

    #[test]
    fn bad_files_and_roles_are_named() {
        let here = Path::new("d.toml");
        let parse = |text: &str| DeployConfig::parse(text, here).unwrap_err().to_string();
        let e = parse("default_role = \"a\"\n[roles.a]\nprocesses = [\"sim\"]\n");
        assert!(
            e.contains("role `a`") && e.contains("`sim` is not a process"),
            "{e}"
        );
        let e = parse("default_role = \"a\"\n[roles.a]\nprocesses = [\"servo\", \"servo\"]\n");
        assert!(e.contains("listed twice"), "{e}");
        let e = parse("default_role = \"b\"\n[roles.a]\nhub = true\nprocesses = []\n");
        assert!(
            e.contains("no role `b`") && e.contains("the roles are a"),
            "{e}"
        );
        let e = parse("default_role = \"a\"\n[roles.a]\nprocesses = []\n");
        assert!(e.contains("neither the hub nor a process"), "{e}");
        let e = parse("default_role = \"a\"\n[roles.a]\nhub = true\nprocesses = []\ncolor = 1\n");
        assert!(e.contains("d.toml") && e.contains("color"), "{e}");
        let deploy = shipped();
        let e = deploy.role("laptop", here).unwrap_err().to_string();
        assert!(e.contains("compute") && e.contains("robot"), "{e}");
    }
}
