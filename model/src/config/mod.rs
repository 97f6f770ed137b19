//! The one configuration loader of every process.
//!
//! Each file under the configuration directory is TOML read with serde into a typed struct that
//! rejects unknown keys, then validated. Every problem is a [`ConfigError`] naming the file, the
//! key and (where the key is in the file) its line; never a panic.

mod keypath;
mod perception;
mod planner;
mod record;
mod robot;
mod sim;

use std::fmt;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

pub use keypath::KeyPath;
pub use perception::*;
pub use planner::*;
pub use record::*;
pub use robot::*;
pub use sim::*;

/// File names inside a configuration directory.
pub const ROBOT_FILE: &str = "robot.toml";
pub const PLANNER_FILE: &str = "planner.toml";
pub const PERCEPTION_FILE: &str = "perception.toml";
pub const SIM_FILE: &str = "sim.toml";
/// What recordings keep.
pub const RECORD_FILE: &str = "record.toml";
pub const ZENOH_FILE: &str = "zenoh.json5";
/// The hub's (the Zenoh router's) configuration.
pub const HUB_FILE: &str = "hub.json5";
/// Which processes each host runs (`hexapod up --role`), read by the launcher.
pub const DEPLOY_FILE: &str = "deploy.toml";

/// Environment variable naming the configuration directory when `--config-dir` is not given.
pub const CONFIG_DIR_ENV: &str = "HEXAPOD_CONFIG_DIR";

/// One problem in one configuration file.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    pub file: PathBuf,
    /// Dotted key path such as `legs[2].hip_yaw_deg`; `None` for whole-file problems.
    pub key: Option<String>,
    /// 1-based line of the key (or of the parse error) in the file, where known.
    pub line: Option<usize>,
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        if let Some(key) = &self.key {
            write!(f, ": key `{key}`")?;
        }
        write!(f, ": {}", self.message)
    }
}

/// Every problem found in a configuration, in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigErrors(pub Vec<ConfigError>);

impl fmt::Display for ConfigErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

impl std::error::Error for ConfigErrors {}

/// A validation problem found in a parsed struct, before it is placed in its file.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    pub key: KeyPath,
    pub message: String,
}

/// Collects validation problems with their key paths.
#[derive(Debug, Default)]
pub struct Problems(pub Vec<Problem>);

impl Problems {
    pub fn push(&mut self, key: KeyPath, message: impl Into<String>) {
        self.0.push(Problem {
            key,
            message: message.into(),
        });
    }

    /// Requires `value > 0` and finite.
    pub fn positive(&mut self, key: KeyPath, value: f64) {
        if !(value.is_finite() && value > 0.0) {
            self.push(key, format!("must be a positive number, got {value}"));
        }
    }

    /// Requires `value >= 0` and finite.
    pub fn non_negative(&mut self, key: KeyPath, value: f64) {
        if !(value.is_finite() && value >= 0.0) {
            self.push(key, format!("must be zero or positive, got {value}"));
        }
    }

    /// Requires `lo <= value <= hi`.
    pub fn within(&mut self, key: KeyPath, value: f64, lo: f64, hi: f64) {
        if !(value.is_finite() && value >= lo && value <= hi) {
            self.push(key, format!("must be within [{lo}, {hi}], got {value}"));
        }
    }

    /// Requires every component finite.
    pub fn finite(&mut self, key: KeyPath, values: &[f64]) {
        if values.iter().any(|v| !v.is_finite()) {
            self.push(key, format!("must be finite, got {values:?}"));
        }
    }
}

/// A configuration struct that can check its own values.
pub trait Validate {
    fn validate(&self, problems: &mut Problems);
}

/// Read, parse and validate one TOML file into `T`.
pub fn load_file<T: DeserializeOwned + Validate>(path: &Path) -> Result<T, ConfigErrors> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        ConfigErrors(vec![ConfigError {
            file: path.to_owned(),
            key: None,
            line: None,
            message: format!("cannot read the file: {e}"),
        }])
    })?;
    parse_str(path, &text)
}

/// Parse and validate TOML text that came from `path` (used for error messages only).
pub fn parse_str<T: DeserializeOwned + Validate>(
    path: &Path,
    text: &str,
) -> Result<T, ConfigErrors> {
    let deserializer = toml::Deserializer::parse(text).map_err(|e| {
        ConfigErrors(vec![ConfigError {
            file: path.to_owned(),
            key: None,
            line: e.span().map(|s| line_of_offset(text, s.start)),
            message: e.message().to_owned(),
        }])
    })?;
    let value: T = serde_path_to_error::deserialize(deserializer).map_err(|e| {
        let key = e.path().to_string();
        let inner = e.into_inner();
        let line = inner
            .span()
            .map(|s| line_of_offset(text, s.start))
            .or_else(|| keypath::line_of_key(text, &key));
        ConfigErrors(vec![ConfigError {
            file: path.to_owned(),
            key: (key != ".").then_some(key),
            line,
            message: inner.message().to_owned(),
        }])
    })?;
    let mut problems = Problems::default();
    value.validate(&mut problems);
    if problems.0.is_empty() {
        return Ok(value);
    }
    Err(ConfigErrors(
        problems
            .0
            .into_iter()
            .map(|p| {
                let key = p.key.to_string();
                ConfigError {
                    file: path.to_owned(),
                    line: keypath::line_of_key(text, &key),
                    key: Some(key),
                    message: p.message,
                }
            })
            .collect(),
    ))
}

fn line_of_offset(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

/// Every configuration file of the stack, loaded from one directory.
#[derive(Debug, Clone)]
pub struct ConfigSet {
    pub dir: PathBuf,
    pub robot: RobotConfig,
    pub planner: PlannerConfig,
    pub perception: PerceptionConfig,
    pub sim: SimConfig,
    pub record: RecordConfig,
    /// Path of the processes' Zenoh JSON5 configuration (read by Zenoh itself).
    pub zenoh_path: PathBuf,
    /// Path of the hub's Zenoh JSON5 configuration.
    pub hub_path: PathBuf,
    /// Path of the hosts' roles (parsed by the launcher).
    pub deploy_path: PathBuf,
}

impl ConfigSet {
    /// Load and validate every file, collecting the problems of all of them.
    pub fn load(dir: &Path) -> Result<Self, ConfigErrors> {
        fn take<T>(r: Result<T, ConfigErrors>, errors: &mut Vec<ConfigError>) -> Option<T> {
            r.map_err(|ConfigErrors(mut e)| errors.append(&mut e)).ok()
        }
        let mut errors = Vec::new();
        let robot = take(load_file::<RobotConfig>(&dir.join(ROBOT_FILE)), &mut errors);
        let planner = take(
            load_file::<PlannerConfig>(&dir.join(PLANNER_FILE)),
            &mut errors,
        );
        let perception = take(
            load_file::<PerceptionConfig>(&dir.join(PERCEPTION_FILE)),
            &mut errors,
        );
        let sim = take(load_file::<SimConfig>(&dir.join(SIM_FILE)), &mut errors);
        let record = take(
            load_file::<RecordConfig>(&dir.join(RECORD_FILE)),
            &mut errors,
        );
        let zenoh_path = dir.join(ZENOH_FILE);
        let hub_path = dir.join(HUB_FILE);
        let deploy_path = dir.join(DEPLOY_FILE);
        for path in [&zenoh_path, &hub_path, &deploy_path] {
            if let Err(e) = std::fs::metadata(path) {
                errors.push(ConfigError {
                    file: path.clone(),
                    key: None,
                    line: None,
                    message: format!("cannot read the file: {e}"),
                });
            }
        }
        match (robot, planner, perception, sim, record) {
            (Some(robot), Some(planner), Some(perception), Some(sim), Some(record))
                if errors.is_empty() =>
            {
                Ok(Self {
                    dir: dir.to_owned(),
                    robot,
                    planner,
                    perception,
                    sim,
                    record,
                    zenoh_path,
                    hub_path,
                    deploy_path,
                })
            }
            _ => Err(ConfigErrors(errors)),
        }
    }

    /// Write this set into `dir` (the TOML files from the typed configurations, the Zenoh and
    /// deployment files copied) and load it back from there: a run's own copy with some values changed, still a
    /// valid configuration, without editing any file as text. The TOML files lose their comments.
    pub fn write_to(&self, dir: &Path) -> Result<ConfigSet, WriteError> {
        fn write<T: serde::Serialize>(
            dir: &Path,
            file: &str,
            config: &T,
        ) -> Result<(), WriteError> {
            let path = dir.join(file);
            let text = toml::to_string(config).map_err(|source| WriteError::Serialize {
                file: path.clone(),
                source,
            })?;
            std::fs::write(&path, text).map_err(|source| WriteError::Io { path, source })
        }
        std::fs::create_dir_all(dir).map_err(|source| WriteError::Io {
            path: dir.to_owned(),
            source,
        })?;
        write(dir, ROBOT_FILE, &self.robot)?;
        write(dir, PLANNER_FILE, &self.planner)?;
        write(dir, PERCEPTION_FILE, &self.perception)?;
        write(dir, SIM_FILE, &self.sim)?;
        write(dir, RECORD_FILE, &self.record)?;
        for (from, file) in [
            (&self.zenoh_path, ZENOH_FILE),
            (&self.hub_path, HUB_FILE),
            (&self.deploy_path, DEPLOY_FILE),
        ] {
            let to = dir.join(file);
            std::fs::copy(from, &to).map_err(|source| WriteError::Io { path: to, source })?;
        }
        Ok(ConfigSet::load(dir)?)
    }
}

/// Why a configuration set could not be written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: cannot write the configuration as TOML: {source}", file.display())]
    Serialize {
        file: PathBuf,
        source: toml::ser::Error,
    },
    #[error("the written configuration does not load: {0}")]
    Invalid(#[from] ConfigErrors),
}

/// Command-line arguments that every process shares for finding its configuration.
#[derive(Debug, Clone, clap::Args)]
pub struct ConfigArgs {
    /// Directory holding robot.toml, planner.toml, perception.toml, sim.toml and zenoh.json5.
    #[arg(long, env = CONFIG_DIR_ENV, default_value = "config")]
    pub config_dir: PathBuf,
}

#[cfg(test)]
mod tests;
