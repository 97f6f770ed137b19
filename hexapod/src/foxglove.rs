//! Foxglove views of the stack's messages, for recordings: the robot's pose as
//! `foxglove.FrameTransform` and the robot and its plan as `foxglove.SceneUpdate`. The map and
//! the cloud need no view: their messages already have the layouts of `foxglove.Grid` and
//! `foxglove.PointCloud`, so the recorder only names their schemas so.
//!
//! The types carry the fields of the Foxglove schemas this project uses (their JSON Schemas are
//! generated from these types); field names follow docs.foxglove.dev.

use hexapod_model::messages::{QuaternionMsg, RobotState, SimTruth, StepPlan, Time, Vector3Msg};
use hexapod_model::trajectory::StepTrajectory;
use hexapod_model::{BodyPose, LegId, RobotModel};
use nalgebra::{UnitQuaternion, Vector3};
use schemars::JsonSchema;
use serde::Serialize;

/// The body frame of the robot's own estimate (the servo's state).
pub use hexapod_model::messages::BODY_FRAME;
/// The ground frame every ground-frame message uses.
pub use hexapod_model::messages::GROUND_FRAME;
/// The body frame of the simulator's ground truth.
pub const TRUTH_BODY_FRAME: &str = "body_truth";

/// `foxglove.FrameTransform`: the pose of `child_frame_id` in `parent_frame_id`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(rename = "foxglove.FrameTransform")]
pub struct FrameTransform {
    pub timestamp: Time,
    pub parent_frame_id: String,
    pub child_frame_id: String,
    pub translation: Vector3Msg,
    pub rotation: QuaternionMsg,
}

/// `foxglove.Color`, components in 0..1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
#[schemars(rename = "foxglove.Color")]
pub struct Color {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

/// `foxglove.Point3`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
#[schemars(rename = "foxglove.Point3")]
pub struct Point3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `foxglove.Pose` (the messages' own [`hexapod_model::messages::Pose`] has its layout).
pub type Pose = hexapod_model::messages::Pose;

/// A `duration` (`sec`, `nsec`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, JsonSchema)]
pub struct Duration {
    pub sec: i32,
    pub nsec: u32,
}

/// `foxglove.CubePrimitive`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(rename = "foxglove.CubePrimitive")]
pub struct CubePrimitive {
    pub pose: Pose,
    pub size: Vector3Msg,
    pub color: Color,
}

/// `foxglove.SpherePrimitive`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(rename = "foxglove.SpherePrimitive")]
pub struct SpherePrimitive {
    pub pose: Pose,
    pub size: Vector3Msg,
    pub color: Color,
}

/// `foxglove.LinePrimitive`; `type` 0 is a line strip, 2 a list of segments.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(rename = "foxglove.LinePrimitive")]
pub struct LinePrimitive {
    #[serde(rename = "type")]
    pub line_type: u8,
    pub pose: Pose,
    pub thickness: f64,
    pub scale_invariant: bool,
    pub points: Vec<Point3>,
    pub color: Color,
    pub colors: Vec<Color>,
    pub indices: Vec<u32>,
}

/// A line strip through `points`.
pub const LINE_STRIP: u8 = 0;
/// Segments between consecutive pairs of `points`.
pub const LINE_LIST: u8 = 2;

/// `foxglove.SceneEntity` (the primitives this project draws).
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(rename = "foxglove.SceneEntity")]
pub struct SceneEntity {
    pub timestamp: Time,
    pub frame_id: String,
    pub id: String,
    pub lifetime: Duration,
    pub frame_locked: bool,
    pub metadata: Vec<KeyValuePair>,
    pub cubes: Vec<CubePrimitive>,
    pub spheres: Vec<SpherePrimitive>,
    pub lines: Vec<LinePrimitive>,
}

/// `foxglove.KeyValuePair`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(rename = "foxglove.KeyValuePair")]
pub struct KeyValuePair {
    pub key: String,
    pub value: String,
}

/// `foxglove.SceneEntityDeletion` (unused, but part of every update).
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(rename = "foxglove.SceneEntityDeletion")]
pub struct SceneEntityDeletion {
    pub timestamp: Time,
    #[serde(rename = "type")]
    pub deletion_type: u8,
    pub id: String,
}

/// `foxglove.SceneUpdate`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[schemars(rename = "foxglove.SceneUpdate")]
pub struct SceneUpdate {
    pub deletions: Vec<SceneEntityDeletion>,
    pub entities: Vec<SceneEntity>,
}

/// The schema name and JSON Schema of a view type.
pub fn schema_of<T: JsonSchema>() -> (String, serde_json::Value) {
    let schema = schemars::schema_for!(T);
    let value = serde_json::to_value(&schema).expect("schemas serialize");
    (T::schema_name().into_owned(), value)
}

const BODY_COLOUR: Color = Color {
    r: 0.35,
    g: 0.45,
    b: 0.6,
    a: 0.8,
};
const LEG_COLOUR: Color = Color {
    r: 0.9,
    g: 0.9,
    b: 0.9,
    a: 1.0,
};
const CONTACT_COLOUR: Color = Color {
    r: 0.1,
    g: 0.8,
    b: 0.2,
    a: 1.0,
};
const SWING_COLOUR: Color = Color {
    r: 1.0,
    g: 0.55,
    b: 0.0,
    a: 1.0,
};
const PLAN_COLOUR: Color = Color {
    r: 0.2,
    g: 0.6,
    b: 1.0,
    a: 1.0,
};

fn vector(v: &Vector3<f64>) -> Vector3Msg {
    Vector3Msg {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

fn point(v: &Vector3<f64>) -> Point3 {
    Point3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

fn pose_msg(position: &Vector3<f64>, rotation: &UnitQuaternion<f64>) -> Pose {
    Pose {
        position: vector(position),
        orientation: QuaternionMsg {
            x: rotation.i,
            y: rotation.j,
            z: rotation.k,
            w: rotation.w,
        },
    }
}

fn identity() -> Pose {
    pose_msg(&Vector3::zeros(), &UnitQuaternion::identity())
}

/// The body's pose as the transform from the ground frame to `child_frame`.
pub fn body_transform(body: &BodyPose, timestamp: Time, child_frame: &str) -> FrameTransform {
    let pose = pose_msg(
        &body.position(),
        &UnitQuaternion::from_matrix(&body.orientation.rotation()),
    );
    FrameTransform {
        timestamp,
        parent_frame_id: GROUND_FRAME.into(),
        child_frame_id: child_frame.into(),
        translation: pose.position,
        rotation: pose.orientation,
    }
}

/// The transforms of a robot state (its own estimate of the body).
pub fn state_transform(state: &RobotState) -> FrameTransform {
    body_transform(&state.body_pose, state.header.timestamp, BODY_FRAME)
}

/// The transforms of the ground truth.
pub fn truth_transform(truth: &SimTruth) -> FrameTransform {
    body_transform(&truth.body_pose, truth.header.timestamp, TRUTH_BODY_FRAME)
}

fn entity(timestamp: Time, frame_id: &str, id: &str) -> SceneEntity {
    SceneEntity {
        timestamp,
        frame_id: frame_id.into(),
        id: id.into(),
        lifetime: Duration::default(),
        frame_locked: true,
        metadata: Vec::new(),
        cubes: Vec::new(),
        spheres: Vec::new(),
        lines: Vec::new(),
    }
}

fn lines(line_type: u8, points: Vec<Point3>, thickness: f64, color: Color) -> LinePrimitive {
    LinePrimitive {
        line_type,
        pose: identity(),
        thickness,
        scale_invariant: false,
        points,
        color,
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

fn sphere(at: &Vector3<f64>, diameter_m: f64, color: Color) -> SpherePrimitive {
    SpherePrimitive {
        pose: pose_msg(at, &UnitQuaternion::identity()),
        size: Vector3Msg {
            x: diameter_m,
            y: diameter_m,
            z: diameter_m,
        },
        color,
    }
}

/// The robot as the servo sees it, in its body frame: the body box, each leg as a line from
/// its hip to its foot, and the feet (green in contact, orange in the air).
pub fn robot_scene(state: &RobotState, model: &RobotModel) -> SceneUpdate {
    let mut robot = entity(state.header.timestamp, BODY_FRAME, "robot");
    robot.cubes.push(CubePrimitive {
        pose: identity(),
        size: Vector3Msg {
            x: model.body.length_m,
            y: model.body.width_m,
            z: model.body.height_m,
        },
        color: BODY_COLOUR,
    });
    let mut segments = Vec::with_capacity(12);
    for leg in LegId::all() {
        let foot = Vector3::from(state.feet_body_m[leg.index()]);
        segments.push(point(&model.hip(leg).position_m));
        segments.push(point(&foot));
        let colour = if state.contacts[leg.index()] {
            CONTACT_COLOUR
        } else {
            SWING_COLOUR
        };
        robot
            .spheres
            .push(sphere(&foot, model.foot_tip_diameter_m.max(0.04), colour));
    }
    robot
        .lines
        .push(lines(LINE_LIST, segments, 0.03, LEG_COLOUR));
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![robot],
    }
}

/// A step plan in the ground frame: the body's and each swing foot's planned path (sampled
/// every 50 ms with the same interpolation the servo runs) and the chosen footholds.
pub fn plan_scene(plan: &StepPlan) -> SceneUpdate {
    let trajectory = StepTrajectory::from_plan(plan);
    let total_s = trajectory.duration_s();
    let n = ((total_s / 0.05).ceil() as usize).max(1);
    let samples: Vec<_> = (0..=n)
        .map(|i| trajectory.sample(total_s * i as f64 / n as f64))
        .collect();
    let mut scene = entity(plan.header.timestamp, GROUND_FRAME, "plan");
    scene.lines.push(lines(
        LINE_STRIP,
        samples.iter().map(|s| point(&s.body_m)).collect(),
        0.02,
        BODY_COLOUR,
    ));
    for leg in plan.swing_legs {
        let Some(leg) = LegId::new(leg) else {
            continue;
        };
        let i = leg.index();
        scene.lines.push(lines(
            LINE_STRIP,
            samples.iter().map(|s| point(&s.feet_m[i])).collect(),
            0.015,
            PLAN_COLOUR,
        ));
        let foothold = Vector3::from(plan.configurations[3].feet_m[i]);
        scene.spheres.push(sphere(&foothold, 0.06, PLAN_COLOUR));
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![scene],
    }
}
