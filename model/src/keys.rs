//! Every Zenoh key expression of the stack, built in one place:
//! `hexapod/<robot_id>/<process>/<topic>` for data and `hexapod/<robot_id>/alive/<process>` for
//! liveliness tokens. No chunk starts with `@` (Zenoh reserves those, and `**` never matches them).

use std::fmt;

/// The first chunk of every key.
pub const ROOT: &str = "hexapod";

/// Whether `chunk` may be one chunk of our keys: non-empty ASCII letters, digits, `_` and `-`
/// (no `/`, no wildcard or reserved characters `* $ ? # @`).
pub fn is_valid_chunk(chunk: &str) -> bool {
    !chunk.is_empty()
        && chunk.len() <= 64
        && chunk
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// The processes of the stack.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Process {
    Perception,
    Planner,
    Servo,
    Sim,
    Launcher,
    Recorder,
    /// A person's commands (`hexapod goal`, `pause`, `resume`, `stop`).
    Operator,
}

impl Process {
    pub const ALL: [Process; 7] = [
        Process::Perception,
        Process::Planner,
        Process::Servo,
        Process::Sim,
        Process::Launcher,
        Process::Recorder,
        Process::Operator,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Process::Perception => "perception",
            Process::Planner => "planner",
            Process::Servo => "servo",
            Process::Sim => "sim",
            Process::Launcher => "launcher",
            Process::Recorder => "recorder",
            Process::Operator => "operator",
        }
    }
}

impl fmt::Display for Process {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A data topic: who publishes it and under which name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// Depth camera point cloud (`sensors/depth/points`), for viewing or from another sensor.
    DepthPoints,
    /// Depth camera image, 16-bit millimetres (`sensors/depth/image`).
    DepthImage,
    /// Depth camera calibration (`sensors/depth/calibration`), with each image.
    DepthCalibration,
    /// IMU orientation (`sensors/imu`).
    Imu,
    ElevationMap,
    /// The mapping process's health and stage times.
    PerceptionStatus,
    StepPlan,
    /// Planner debug layers.
    CostMap,
    Footholds,
    TerrainProfiles,
    /// Queryable: the planner's current plan and configuration.
    PlannerStatus,
    RobotState,
    ServoStatus,
    StepComplete,
    /// Simulator ground truth.
    SimTruth,
    /// An operator's new goal, for the planner.
    OperatorGoal,
    /// An operator's commands to the servo: finish the step and hold, walk on, quick stop.
    OperatorPause,
    OperatorResume,
    OperatorStop,
}

impl Topic {
    pub const ALL: [Topic; 19] = [
        Topic::DepthPoints,
        Topic::DepthImage,
        Topic::DepthCalibration,
        Topic::Imu,
        Topic::ElevationMap,
        Topic::PerceptionStatus,
        Topic::StepPlan,
        Topic::CostMap,
        Topic::Footholds,
        Topic::TerrainProfiles,
        Topic::PlannerStatus,
        Topic::RobotState,
        Topic::ServoStatus,
        Topic::StepComplete,
        Topic::SimTruth,
        Topic::OperatorGoal,
        Topic::OperatorPause,
        Topic::OperatorResume,
        Topic::OperatorStop,
    ];

    /// The key's chunks after `hexapod/<robot_id>/`.
    pub fn suffix(self) -> &'static str {
        match self {
            Topic::DepthPoints => "sensors/depth/points",
            Topic::DepthImage => "sensors/depth/image",
            Topic::DepthCalibration => "sensors/depth/calibration",
            Topic::Imu => "sensors/imu",
            Topic::ElevationMap => "perception/elevation_map",
            Topic::PerceptionStatus => "perception/status",
            Topic::StepPlan => "planner/step_plan",
            Topic::CostMap => "planner/debug/cost_map",
            Topic::Footholds => "planner/debug/footholds",
            Topic::TerrainProfiles => "planner/debug/terrain_profiles",
            Topic::PlannerStatus => "planner/status",
            Topic::RobotState => "servo/state",
            Topic::ServoStatus => "servo/status",
            Topic::StepComplete => "servo/step_complete",
            Topic::SimTruth => "sim/truth",
            Topic::OperatorGoal => "operator/goal",
            Topic::OperatorPause => "operator/pause",
            Topic::OperatorResume => "operator/resume",
            Topic::OperatorStop => "operator/stop",
        }
    }

    /// The process that publishes the topic (whose liveliness token says it is there).
    pub fn publisher(self) -> Process {
        match self {
            Topic::DepthPoints
            | Topic::DepthImage
            | Topic::DepthCalibration
            | Topic::Imu
            | Topic::SimTruth => Process::Sim,
            Topic::ElevationMap | Topic::PerceptionStatus => Process::Perception,
            Topic::StepPlan
            | Topic::CostMap
            | Topic::Footholds
            | Topic::TerrainProfiles
            | Topic::PlannerStatus => Process::Planner,
            Topic::RobotState | Topic::ServoStatus | Topic::StepComplete => Process::Servo,
            Topic::OperatorGoal
            | Topic::OperatorPause
            | Topic::OperatorResume
            | Topic::OperatorStop => Process::Operator,
        }
    }
}

/// The robot id and topic of a key of any robot (`hexapod/<id>/<topic>`); `None` for keys that
/// are not a topic (liveliness tokens, virtual CAN buses, others').
pub fn parse_topic(key: &str) -> Option<(&str, Topic)> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
    let (robot_id, suffix) = rest.split_once('/')?;
    let topic = Topic::ALL.into_iter().find(|t| t.suffix() == suffix)?;
    is_valid_chunk(robot_id).then_some((robot_id, topic))
}

/// Why a robot id cannot be used in keys.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("robot id `{0}` cannot be a key-expression chunk: use letters, digits, `_` or `-`")]
pub struct InvalidRobotId(pub String);

/// The keys of one robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    robot_id: String,
}

impl Keys {
    pub fn new(robot_id: &str) -> Result<Self, InvalidRobotId> {
        if is_valid_chunk(robot_id) {
            Ok(Self {
                robot_id: robot_id.to_owned(),
            })
        } else {
            Err(InvalidRobotId(robot_id.to_owned()))
        }
    }

    pub fn robot_id(&self) -> &str {
        &self.robot_id
    }

    /// The key of a data topic, e.g. `hexapod/r1/perception/elevation_map`.
    pub fn topic(&self, topic: Topic) -> String {
        format!("{ROOT}/{}/{}", self.robot_id, topic.suffix())
    }

    /// The liveliness token of a process, e.g. `hexapod/r1/alive/planner`.
    pub fn alive(&self, process: Process) -> String {
        format!("{ROOT}/{}/alive/{}", self.robot_id, process.name())
    }

    /// Everything alive on this robot: `hexapod/r1/alive/*`.
    pub fn alive_any(&self) -> String {
        format!("{ROOT}/{}/alive/*", self.robot_id)
    }

    /// Every key of this robot: `hexapod/r1/**`.
    pub fn all(&self) -> String {
        format!("{ROOT}/{}/**", self.robot_id)
    }

    /// The virtual CAN buses (hosts without SocketCAN): one key for every bus of the robot,
    /// each message one sender's frames of a cycle for all its buses, `hexapod/r1/can/frames`.
    pub fn virtual_can(&self) -> String {
        format!("{ROOT}/{}/can/frames", self.robot_id)
    }

    /// The topic a concrete key belongs to, if it is one of this robot's data keys.
    pub fn topic_of(&self, key: &str) -> Option<Topic> {
        let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
        let rest = rest
            .strip_prefix(self.robot_id.as_str())?
            .strip_prefix('/')?;
        Topic::ALL.into_iter().find(|t| t.suffix() == rest)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_parse_back_from_their_keys_with_their_publisher() {
        let keys = Keys::new("r-7").unwrap();
        for topic in Topic::ALL {
            assert_eq!(parse_topic(&keys.topic(topic)), Some(("r-7", topic)));
        }
        assert_eq!(Topic::Imu.publisher(), Process::Sim);
        assert_eq!(Topic::ElevationMap.publisher(), Process::Perception);
        assert_eq!(Topic::StepPlan.publisher(), Process::Planner);
        assert_eq!(Topic::RobotState.publisher(), Process::Servo);
        assert_eq!(parse_topic("hexapod/r1/alive/servo"), None);
        assert_eq!(parse_topic("hexapod/r1/can/frames"), None);
        assert_eq!(parse_topic("other/r1/servo/state"), None);
        assert_eq!(parse_topic("hexapod/servo/state"), None);
    }

    #[test]
    fn keys_have_the_documented_shape() {
        let keys = Keys::new("r1").unwrap();
        assert_eq!(
            keys.topic(Topic::ElevationMap),
            "hexapod/r1/perception/elevation_map"
        );
        assert_eq!(keys.topic(Topic::StepPlan), "hexapod/r1/planner/step_plan");
        assert_eq!(keys.topic(Topic::RobotState), "hexapod/r1/servo/state");
        assert_eq!(
            keys.topic(Topic::DepthPoints),
            "hexapod/r1/sensors/depth/points"
        );
        assert_eq!(keys.topic(Topic::Imu), "hexapod/r1/sensors/imu");
        assert_eq!(keys.topic(Topic::SimTruth), "hexapod/r1/sim/truth");
        assert_eq!(keys.topic(Topic::OperatorGoal), "hexapod/r1/operator/goal");
        assert_eq!(keys.topic(Topic::OperatorStop), "hexapod/r1/operator/stop");
        assert_eq!(keys.alive(Process::Planner), "hexapod/r1/alive/planner");
        assert_eq!(keys.all(), "hexapod/r1/**");
    }

    #[test]
    fn no_chunk_is_reserved_or_a_wildcard() {
        let keys = Keys::new("robot-7").unwrap();
        let mut all: Vec<String> = Topic::ALL.iter().map(|t| keys.topic(*t)).collect();
        all.extend(Process::ALL.iter().map(|p| keys.alive(*p)));
        all.push(keys.virtual_can());
        for key in &all {
            for chunk in key.split('/') {
                assert!(is_valid_chunk(chunk), "bad chunk `{chunk}` in {key}");
            }
        }
        // All distinct, and each topic key maps back to its topic.
        let mut sorted = all.clone();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), all.len());
        for t in Topic::ALL {
            assert_eq!(keys.topic_of(&keys.topic(t)), Some(t));
        }
        assert_eq!(keys.topic_of("hexapod/other/servo/state"), None);
    }

    #[test]
    fn robot_ids_that_would_break_keys_are_refused() {
        for bad in ["", "r/1", "r*", "@r", "r$", "r?", "r#", "a b"] {
            assert!(Keys::new(bad).is_err(), "{bad:?} accepted");
        }
        assert!(Keys::new("r_1-A").is_ok());
    }
}
