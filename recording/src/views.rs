//! Foxglove views of the stack's messages, for recordings and for the live view (`hexapod
//! view`): one home for what each message looks like in Foxglove's 3D panel. Each view is a
//! message of Foxglove's own schemas (the official `foxglove` crate's protobuf types), so the
//! recorder and the live server write the same bytes under the same schema.
//!
//! - `/tf` (`foxglove.FrameTransform`): `ground` -> `body` from the servo's estimate, `ground` ->
//!   `body_truth` from the simulator;
//! - `/scene/robot`: the body box, each leg from its hip to its foot, the feet green in contact
//!   and orange in the air;
//! - `/scene/support`: the support polygon of the feet in contact and the body's centre over
//!   it, coloured by its stability margin against D_stab (eq. 16);
//! - `/scene/plan`: the planned body and swing-foot paths and the chosen footholds;
//! - `/scene/footholds`: the foothold search's candidates, coloured by their cost J (eq. 14);
//! - `/scene/profiles`: each swing leg's terrain profile and the generalized trapezoid over it
//!   (Table II), drawn in the vertical plane from its start to its end foothold.
//!
//! The bulk data (depth image and calibration, cloud, elevation and cost maps) needs no view:
//! it already travels in Foxglove's schemas.

use foxglove::messages as fg;
use foxglove::{Encode, Schema};
use hexapod_model::config::ConfigSet;
use hexapod_model::geometry::ConvexPolygon;
use hexapod_model::messages::{
    self, Footholds, Message, RobotState, SimTruth, StepPlan, TerrainProfiles, Time,
};
use hexapod_model::trajectory::StepTrajectory;
use hexapod_model::{BodyPose, LegId, ModelError, RobotModel};
use nalgebra::{UnitQuaternion, Vector2, Vector3};

/// The body frame of the robot's own estimate (the servo's state).
pub use hexapod_model::messages::BODY_FRAME;
/// The ground frame every ground-frame message uses.
pub use hexapod_model::messages::GROUND_FRAME;
/// The body frame of the simulator's ground truth.
pub const TRUTH_BODY_FRAME: &str = "body_truth";

pub const TF_TOPIC: &str = "/tf";
pub const ROBOT_TOPIC: &str = "/scene/robot";
pub const SUPPORT_TOPIC: &str = "/scene/support";
pub const PLAN_TOPIC: &str = "/scene/plan";
pub const FOOTHOLDS_TOPIC: &str = "/scene/footholds";
pub const PROFILES_TOPIC: &str = "/scene/profiles";

/// Every view topic and its schema name, as the recorder and the live server advertise them.
pub const VIEW_TOPICS: [(&str, &str); 6] = [
    (TF_TOPIC, "foxglove.FrameTransform"),
    (ROBOT_TOPIC, "foxglove.SceneUpdate"),
    (SUPPORT_TOPIC, "foxglove.SceneUpdate"),
    (PLAN_TOPIC, "foxglove.SceneUpdate"),
    (FOOTHOLDS_TOPIC, "foxglove.SceneUpdate"),
    (PROFILES_TOPIC, "foxglove.SceneUpdate"),
];

/// One view message: the topic it goes to and what it is.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    pub topic: &'static str,
    pub message: ViewMessage,
    /// Its time: the stamp of the message it was made from.
    pub timestamp: Time,
}

#[derive(Debug, Clone, PartialEq)]
pub enum ViewMessage {
    Transform(fg::FrameTransform),
    Scene(fg::SceneUpdate),
}

impl ViewMessage {
    /// The Foxglove schema (`foxglove.FrameTransform` or `foxglove.SceneUpdate`, protobuf with
    /// its `FileDescriptorSet`).
    pub fn schema(&self) -> Schema {
        match self {
            ViewMessage::Transform(_) => fg::FrameTransform::get_schema(),
            ViewMessage::Scene(_) => fg::SceneUpdate::get_schema(),
        }
        .expect("Foxglove's types have their schemas")
    }

    /// `protobuf`, as Foxglove's types are encoded.
    pub fn message_encoding() -> String {
        fg::SceneUpdate::get_message_encoding()
    }

    /// The message's protobuf bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut bytes = Vec::new();
        // Encoding into a Vec only fails for want of room, which a Vec makes.
        let encoded = match self {
            ViewMessage::Transform(m) => m.encode(&mut bytes),
            ViewMessage::Scene(m) => m.encode(&mut bytes),
        };
        debug_assert!(encoded.is_ok());
        bytes
    }

    #[cfg(test)]
    pub fn scene(&self) -> Option<&fg::SceneUpdate> {
        match self {
            ViewMessage::Scene(s) => Some(s),
            ViewMessage::Transform(_) => None,
        }
    }
}

/// Makes the views of the stack's messages: what a message alone does not hold (the robot's
/// geometry, D_stab, the plan a step's profiles belong to) it keeps here.
#[derive(Debug, Clone, Default)]
pub struct Views {
    model: Option<RobotModel>,
    stability_margin_m: Option<f64>,
    /// The latest plan: its swing feet's start and end place the step's terrain profiles.
    plan: Option<StepPlan>,
}

impl Views {
    /// With `model`, the robot is drawn in `/scene/robot`; with D_stab (planner.toml's
    /// `program.stability_margin_m`), the support polygon is coloured by the margin against
    /// it, else by its sign alone.
    pub fn new(model: Option<RobotModel>, stability_margin_m: Option<f64>) -> Self {
        Self {
            model,
            stability_margin_m,
            plan: None,
        }
    }

    /// The views a configuration gives: its robot and its D_stab.
    pub fn from_set(set: &ConfigSet) -> Result<Self, ModelError> {
        Ok(Self::new(
            Some(RobotModel::from_config(&set.robot)?),
            Some(set.planner.program.stability_margin_m),
        ))
    }

    /// The body's COG offset (robot.toml's `body.cog_offset_m`), none without a model.
    fn cog_offset_m(&self) -> Vector3<f64> {
        self.model
            .as_ref()
            .map_or_else(Vector3::zeros, |m| m.body.cog_offset_m)
    }

    /// The views of one sample with its Zenoh `encoding` (e.g.
    /// `application/json;hexapod.RobotState`); none for a sample that does not decode or has
    /// no view.
    pub fn of(&mut self, encoding: &str, payload: &[u8]) -> Vec<View> {
        let Some((_, schema)) = encoding.split_once(';') else {
            return Vec::new();
        };
        fn decoded<M: Message>(schema: &str, payload: &[u8]) -> Option<M> {
            (schema == M::SCHEMA)
                .then(|| messages::decode::<M>(payload, Some(schema)).ok())
                .flatten()
        }
        let mut views = Vec::new();
        let mut push = |topic, timestamp, message| {
            views.push(View {
                topic,
                message,
                timestamp,
            })
        };
        if let Some(state) = decoded::<RobotState>(schema, payload) {
            let t = state.header.timestamp;
            push(TF_TOPIC, t, ViewMessage::Transform(state_transform(&state)));
            if let Some(model) = &self.model {
                push(
                    ROBOT_TOPIC,
                    t,
                    ViewMessage::Scene(robot_scene(&state, model)),
                );
            }
            push(
                SUPPORT_TOPIC,
                t,
                ViewMessage::Scene(support_scene(
                    &state,
                    &self.cog_offset_m(),
                    self.stability_margin_m,
                )),
            );
        } else if let Some(truth) = decoded::<SimTruth>(schema, payload) {
            let t = truth.header.timestamp;
            push(TF_TOPIC, t, ViewMessage::Transform(truth_transform(&truth)));
        } else if let Some(plan) = decoded::<StepPlan>(schema, payload) {
            let t = plan.header.timestamp;
            push(PLAN_TOPIC, t, ViewMessage::Scene(plan_scene(&plan)));
            self.plan = Some(plan);
        } else if let Some(footholds) = decoded::<Footholds>(schema, payload) {
            let t = footholds.header.timestamp;
            push(
                FOOTHOLDS_TOPIC,
                t,
                ViewMessage::Scene(footholds_scene(&footholds)),
            );
        } else if let Some(profiles) = decoded::<TerrainProfiles>(schema, payload) {
            let t = profiles.header.timestamp;
            // A step's profiles come with its plan; without that plan they have no place.
            if let Some(plan) = self
                .plan
                .as_ref()
                .filter(|p| p.step_index == profiles.step_index)
            {
                push(
                    PROFILES_TOPIC,
                    t,
                    ViewMessage::Scene(profiles_scene(&profiles, plan)),
                );
            }
        }
        views
    }
}

const fn colour(r: f64, g: f64, b: f64, a: f64) -> fg::Color {
    fg::Color { r, g, b, a }
}

const BODY_COLOUR: fg::Color = colour(0.35, 0.45, 0.6, 0.8);
const LEG_COLOUR: fg::Color = colour(0.9, 0.9, 0.9, 1.0);
const CONTACT_COLOUR: fg::Color = colour(0.1, 0.8, 0.2, 1.0);
const SWING_COLOUR: fg::Color = colour(1.0, 0.55, 0.0, 1.0);
const PLAN_COLOUR: fg::Color = colour(0.2, 0.6, 1.0, 1.0);
/// The margin at D_stab or more.
pub const STABLE_COLOUR: fg::Color = colour(0.1, 0.8, 0.2, 1.0);
/// Inside the support polygon, but nearer its edge than D_stab.
pub const MARGINAL_COLOUR: fg::Color = colour(1.0, 0.75, 0.0, 1.0);
/// Outside the support polygon: the robot tips.
pub const UNSTABLE_COLOUR: fg::Color = colour(0.9, 0.1, 0.1, 1.0);
const PROFILE_COLOUR: fg::Color = colour(0.6, 0.4, 0.2, 1.0);
const TRAPEZOID_COLOUR: fg::Color = colour(0.9, 0.3, 0.9, 1.0);

/// The colour of a stability margin against D_stab (or, without D_stab, its sign).
pub fn margin_colour(margin_m: f64, stability_margin_m: Option<f64>) -> fg::Color {
    // No margin (fewer than three feet down) is as unstable as a negative one.
    if margin_m.is_nan() || margin_m < 0.0 {
        UNSTABLE_COLOUR
    } else if margin_m >= stability_margin_m.unwrap_or(0.0) {
        STABLE_COLOUR
    } else {
        MARGINAL_COLOUR
    }
}

fn timestamp(time: &Time) -> fg::Timestamp {
    fg::Timestamp::new(time.sec, time.nsec)
}

fn vector(v: &Vector3<f64>) -> fg::Vector3 {
    fg::Vector3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

fn point(v: &Vector3<f64>) -> fg::Point3 {
    fg::Point3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

fn quaternion(rotation: &UnitQuaternion<f64>) -> fg::Quaternion {
    fg::Quaternion {
        x: rotation.i,
        y: rotation.j,
        z: rotation.k,
        w: rotation.w,
    }
}

fn pose(position: &Vector3<f64>, rotation: &UnitQuaternion<f64>) -> fg::Pose {
    fg::Pose {
        position: Some(vector(position)),
        orientation: Some(quaternion(rotation)),
    }
}

fn identity() -> fg::Pose {
    pose(&Vector3::zeros(), &UnitQuaternion::identity())
}

/// The body's pose as the transform from the ground frame to `child_frame`.
pub fn body_transform(body: &BodyPose, time: Time, child_frame: &str) -> fg::FrameTransform {
    let rotation = UnitQuaternion::from_matrix(&body.orientation.rotation());
    fg::FrameTransform {
        timestamp: Some(timestamp(&time)),
        parent_frame_id: GROUND_FRAME.into(),
        child_frame_id: child_frame.into(),
        translation: Some(vector(&body.position())),
        rotation: Some(quaternion(&rotation)),
    }
}

/// The transform of a robot state (its own estimate of the body).
pub fn state_transform(state: &RobotState) -> fg::FrameTransform {
    body_transform(&state.body_pose, state.header.timestamp, BODY_FRAME)
}

/// The transform of the ground truth.
pub fn truth_transform(truth: &SimTruth) -> fg::FrameTransform {
    body_transform(&truth.body_pose, truth.header.timestamp, TRUTH_BODY_FRAME)
}

fn entity(time: &Time, frame_id: &str, id: &str) -> fg::SceneEntity {
    fg::SceneEntity {
        timestamp: Some(timestamp(time)),
        frame_id: frame_id.into(),
        id: id.into(),
        frame_locked: true,
        ..Default::default()
    }
}

fn lines(
    line_type: fg::line_primitive::Type,
    points: Vec<fg::Point3>,
    thickness: f64,
    color: fg::Color,
) -> fg::LinePrimitive {
    fg::LinePrimitive {
        r#type: line_type as i32,
        pose: Some(identity()),
        thickness,
        scale_invariant: false,
        points,
        color: Some(color),
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

fn sphere(at: &Vector3<f64>, diameter_m: f64, color: fg::Color) -> fg::SpherePrimitive {
    fg::SpherePrimitive {
        pose: Some(pose(at, &UnitQuaternion::identity())),
        size: Some(fg::Vector3 {
            x: diameter_m,
            y: diameter_m,
            z: diameter_m,
        }),
        color: Some(color),
    }
}

fn scene(entities: Vec<fg::SceneEntity>) -> fg::SceneUpdate {
    fg::SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

fn key_value(key: &str, value: String) -> fg::KeyValuePair {
    fg::KeyValuePair {
        key: key.into(),
        value,
    }
}

use fg::line_primitive::Type::{LineList, LineLoop, LineStrip};

/// The robot as the servo sees it, in its body frame: the body box, each leg as a line from
/// its hip to its foot, and the feet (green in contact, orange in the air).
pub fn robot_scene(state: &RobotState, model: &RobotModel) -> fg::SceneUpdate {
    let mut robot = entity(&state.header.timestamp, BODY_FRAME, "robot");
    robot.cubes.push(fg::CubePrimitive {
        pose: Some(identity()),
        size: Some(fg::Vector3 {
            x: model.body.length_m,
            y: model.body.width_m,
            z: model.body.height_m,
        }),
        color: Some(BODY_COLOUR),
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
        .push(lines(LineList, segments, 0.03, LEG_COLOUR));
    scene(vec![robot])
}

/// The support polygon of a state's feet in contact, in the ground frame, and the COG (the
/// body's, `cog_offset_m` from its origin in the body frame: the planner's) projected onto the
/// feet's mean height, both coloured by the stability margin against D_stab; the margin, in
/// metres, in the entity's metadata.
pub fn support_scene(
    state: &RobotState,
    cog_offset_m: &Vector3<f64>,
    stability_margin_m: Option<f64>,
) -> fg::SceneUpdate {
    let body = &state.body_pose;
    let feet: Vec<Vector3<f64>> = LegId::all()
        .filter(|leg| state.contacts[leg.index()])
        .map(|leg| body.body_to_ground(&Vector3::from(state.feet_body_m[leg.index()])))
        .collect();
    let polygon =
        ConvexPolygon::hull_of(&feet.iter().map(|f| f.xy()).collect::<Vec<Vector2<f64>>>());
    let cog = body.body_to_ground(cog_offset_m);
    let margin_m = polygon.margin(&cog.xy());
    let colour = margin_colour(margin_m, stability_margin_m);
    let ground_z_m = match feet.len() {
        0 => cog.z,
        n => feet.iter().map(|f| f.z).sum::<f64>() / n as f64,
    };
    let mut support = entity(&state.header.timestamp, GROUND_FRAME, "support");
    support.metadata.push(key_value(
        "stability_margin_m",
        if margin_m.is_finite() {
            format!("{margin_m:.4}")
        } else {
            "none".into()
        },
    ));
    if let Some(d) = stability_margin_m {
        support
            .metadata
            .push(key_value("d_stab_m", format!("{d:.4}")));
    }
    // The hull's corners at the height of the foot each is.
    let corners: Vec<fg::Point3> = polygon
        .vertices()
        .iter()
        .filter_map(|v| feet.iter().find(|f| (f.xy() - v).norm() < 1e-9))
        .map(point)
        .collect();
    if corners.len() >= 3 {
        support.lines.push(lines(LineLoop, corners, 0.02, colour));
    }
    let cog_on_ground = Vector3::new(cog.x, cog.y, ground_z_m);
    support.spheres.push(sphere(&cog_on_ground, 0.08, colour));
    support.lines.push(lines(
        LineList,
        vec![point(&cog), point(&cog_on_ground)],
        0.01,
        colour,
    ));
    scene(vec![support])
}

/// A step plan in the ground frame: the body's and each swing foot's planned path (sampled
/// every 50 ms with the same interpolation the servo runs) and the chosen footholds.
pub fn plan_scene(plan: &StepPlan) -> fg::SceneUpdate {
    let trajectory = StepTrajectory::from_plan(plan);
    let total_s = trajectory.duration_s();
    let n = ((total_s / 0.05).ceil() as usize).max(1);
    let samples: Vec<_> = (0..=n)
        .map(|i| trajectory.sample(total_s * i as f64 / n as f64))
        .collect();
    let mut plan_entity = entity(&plan.header.timestamp, GROUND_FRAME, "plan");
    plan_entity.metadata.push(key_value(
        "min_stability_margin_m",
        format!("{:.4}", plan.min_stability_margin_m),
    ));
    plan_entity.lines.push(lines(
        LineStrip,
        samples.iter().map(|s| point(&s.body_m)).collect(),
        0.02,
        BODY_COLOUR,
    ));
    for leg in plan.swing_legs.iter().filter_map(|&n| LegId::new(n)) {
        let i = leg.index();
        plan_entity.lines.push(lines(
            LineStrip,
            samples.iter().map(|s| point(&s.feet_m[i])).collect(),
            0.015,
            PLAN_COLOUR,
        ));
        let foothold = Vector3::from(plan.configurations[3].feet_m[i]);
        plan_entity
            .spheres
            .push(sphere(&foothold, 0.06, PLAN_COLOUR));
    }
    scene(vec![plan_entity])
}

/// The colour of a foothold candidate's cost, from green (the least of its leg's) to red (the
/// most).
fn cost_colour(cost: f64, least: f64, most: f64) -> fg::Color {
    let t = if most > least {
        ((cost - least) / (most - least)).clamp(0.0, 1.0)
    } else {
        0.0
    };
    colour(t, 1.0 - t, 0.1, 0.9)
}

/// A step's foothold search: each swing leg's feasible candidates, coloured by their cost J
/// (eq. 14) from its least (green) to its most (red), the chosen one larger and blue, and the
/// search centre (the RCMKM foothold moved by the body's displacement) as a small white ball.
pub fn footholds_scene(footholds: &Footholds) -> fg::SceneUpdate {
    let mut entities = Vec::with_capacity(footholds.legs.len());
    for leg in &footholds.legs {
        let mut e = entity(
            &footholds.header.timestamp,
            GROUND_FRAME,
            &format!("footholds/leg{}", leg.leg),
        );
        let (least, most) = leg
            .candidate_costs
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &c| {
                (lo.min(c), hi.max(c))
            });
        e.metadata
            .push(key_value("candidates", leg.candidates_m.len().to_string()));
        for (candidate, &cost) in leg.candidates_m.iter().zip(&leg.candidate_costs) {
            e.spheres.push(sphere(
                &Vector3::from(*candidate),
                0.02,
                cost_colour(cost, least, most),
            ));
        }
        e.spheres
            .push(sphere(&Vector3::from(leg.chosen_m), 0.06, PLAN_COLOUR));
        e.spheres.push(sphere(
            &Vector3::from(leg.search_centre_m),
            0.03,
            LEG_COLOUR,
        ));
        entities.push(e);
    }
    scene(entities)
}

/// The generalized trapezoid's outline in (distance along, height) from its parameters: up at
/// K1 from the start foothold to the top, level, down at K2 to the end foothold.
fn trapezoid_outline(t: &messages::Trapezoid, length_m: f64, start_z_m: f64) -> Vec<[f64; 2]> {
    let top_m = start_z_m + t.h1_m;
    let end_z_m = top_m - t.h2_m;
    let rise_m = if t.k1 > 0.0 { t.h1_m / t.k1 } else { 0.0 };
    let fall_m = if t.k2 > 0.0 { t.h2_m / t.k2 } else { 0.0 };
    let up_s = rise_m.clamp(0.0, length_m);
    let down_s = (length_m - fall_m).clamp(up_s, length_m);
    vec![
        [0.0, start_z_m],
        [up_s, top_m],
        [down_s, top_m],
        [length_m, end_z_m],
    ]
}

/// A step's terrain profiles (section 4.1, Fig. 6) in the ground frame: each swing leg's
/// sampled profile and its generalized trapezoid (Table II) in the vertical plane through its
/// start and end footholds, which `plan` (the same step's) gives.
pub fn profiles_scene(profiles: &TerrainProfiles, plan: &StepPlan) -> fg::SceneUpdate {
    let mut entities = Vec::with_capacity(profiles.legs.len());
    for trapezoid in &profiles.legs {
        let Some(leg) = LegId::new(trapezoid.leg) else {
            continue;
        };
        let i = leg.index();
        let start = Vector3::from(plan.configurations[0].feet_m[i]);
        let end = Vector3::from(plan.configurations[3].feet_m[i]);
        let along = (end - start).xy();
        let length_m = along.norm();
        let direction = if length_m > 1e-9 {
            along / length_m
        } else {
            Vector2::x()
        };
        let place = |&[s, z]: &[f64; 2]| {
            point(&Vector3::new(
                start.x + direction.x * s,
                start.y + direction.y * s,
                z,
            ))
        };
        let mut e = entity(
            &profiles.header.timestamp,
            GROUND_FRAME,
            &format!("profiles/leg{}", trapezoid.leg),
        );
        for (key, value) in [
            ("k1", trapezoid.k1),
            ("k2", trapezoid.k2),
            ("h1_m", trapezoid.h1_m),
            ("h2_m", trapezoid.h2_m),
            ("clearance_m", trapezoid.clearance_m),
        ] {
            e.metadata.push(key_value(key, format!("{value:.4}")));
        }
        e.lines.push(lines(
            LineStrip,
            trapezoid.profile_m.iter().map(place).collect(),
            0.01,
            PROFILE_COLOUR,
        ));
        e.lines.push(lines(
            LineStrip,
            trapezoid_outline(trapezoid, length_m, start.z)
                .iter()
                .map(place)
                .collect(),
            0.015,
            TRAPEZOID_COLOUR,
        ));
        entities.push(e);
    }
    scene(entities)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::robot_state;
    use foxglove::Decode;
    use hexapod_model::messages::{FeaturedConfiguration, Header, LegFootholds, Trapezoid};
    use hexapod_model::YawPitchRoll;

    /// A level body at `(x_m, 0, 1)` over six feet on the ground at x = -0.6, 0, 0.6 and
    /// y = +-0.4, those of the leg indices `lifted` in the air.
    fn standing_at(x_m: f64, lifted: &[usize]) -> RobotState {
        let mut state = robot_state(1);
        state.body_pose = BodyPose::new(Vector3::new(x_m, 0.0, 1.0), YawPitchRoll::default());
        let feet = [
            [0.6, 0.4],
            [0.0, 0.4],
            [-0.6, 0.4],
            [-0.6, -0.4],
            [0.0, -0.4],
            [0.6, -0.4],
        ];
        for (i, [x, y]) in feet.iter().enumerate() {
            state.feet_body_m[i] = [x - x_m, *y, -1.0];
            state.contacts[i] = !lifted.contains(&i);
        }
        state
    }

    fn support_of(state: &RobotState) -> (fg::SceneEntity, String) {
        // The COG 3 cm below the body's centre, as robot.toml has it: the same margins.
        let scene = support_scene(state, &Vector3::new(0.0, 0.0, -0.03), Some(0.125));
        let entity = scene.entities[0].clone();
        let margin = entity
            .metadata
            .iter()
            .find(|kv| kv.key == "stability_margin_m")
            .unwrap()
            .value
            .clone();
        (entity, margin)
    }

    #[test]
    fn the_support_polygon_is_the_contact_feet_hull_coloured_by_the_margin_against_d_stab() {
        // Centred over the 1.2 x 0.8 m rectangle: 0.4 m from its long sides.
        let (entity, margin) = support_of(&standing_at(0.0, &[]));
        assert_eq!(margin, "0.4000");
        let outline = &entity.lines[0];
        assert_eq!(outline.r#type, LineLoop as i32);
        // The middle feet lie on the long sides: four corners, at the feet's height.
        assert_eq!(outline.points.len(), 4);
        assert!(outline.points.iter().all(|p| p.z.abs() < 1e-12));
        assert_eq!(outline.color, Some(STABLE_COLOUR));
        assert_eq!(entity.spheres[0].color, Some(STABLE_COLOUR));
        // The body at 0.5 m and its COG 5 cm ahead of it: 0.05 m from the front edge, inside
        // but nearer than D_stab.
        let scene = support_scene(
            &standing_at(0.5, &[]),
            &Vector3::new(0.05, 0.0, 0.0),
            Some(0.125),
        );
        let entity = &scene.entities[0];
        assert_eq!(entity.metadata[0].value, "0.0500");
        assert_eq!(entity.spheres[0].color, Some(MARGINAL_COLOUR));
        let cog = entity.spheres[0].pose.unwrap().position.unwrap();
        assert!((cog.x - 0.55).abs() < 1e-12 && cog.z.abs() < 1e-12);
        // On the tripod of legs 2, 4, 6 (the others lifted), at x = 0.35: the triangle's edge
        // from (0, 0.4) to (0.6, -0.4) passes x = 0.3 at y = 0, so the centre is outside.
        let (entity, margin) = support_of(&standing_at(0.35, &[0, 2, 4]));
        let margin: f64 = margin.parse().unwrap();
        // The distance from (0.35, 0) to that edge: 0.05 * 0.8 / 1.0.
        assert!((margin + 0.04).abs() < 1e-4, "{margin}");
        assert_eq!(entity.lines[0].points.len(), 3);
        assert_eq!(entity.spheres[0].color, Some(UNSTABLE_COLOUR));
    }

    fn plan(step_index: u64) -> StepPlan {
        let mut configurations: [FeaturedConfiguration; 4] =
            std::array::from_fn(|_| FeaturedConfiguration {
                body_m: [0.0, 0.0, 1.0],
                feet_m: [[0.0; 3]; 6],
            });
        // Leg 1 swings from (1, 1, 0) to (1.3, 1.4, 0.15): 0.5 m along (0.6, 0.8).
        configurations[0].feet_m[0] = [1.0, 1.0, 0.0];
        configurations[3].feet_m[0] = [1.3, 1.4, 0.15];
        StepPlan {
            header: Header::new(Time::from_nanos(7), 1, GROUND_FRAME),
            step_index,
            swing_legs: [1, 3, 5],
            start_orientation: YawPitchRoll::default(),
            end_orientation: YawPitchRoll::default(),
            configurations,
            segment_durations_s: [1.0, 1.0, 1.0],
            min_stability_margin_m: 0.13,
        }
    }

    #[test]
    fn a_profile_and_its_trapezoid_stand_in_the_plane_of_the_leg_s_step() {
        let profiles = TerrainProfiles {
            header: Header::new(Time::from_nanos(8), 1, GROUND_FRAME),
            step_index: 4,
            legs: vec![Trapezoid {
                leg: 1,
                k1: 2.0,
                k2: 1.0,
                h1_m: 0.2,
                h2_m: 0.05,
                clearance_m: 0.05,
                profile_m: vec![[0.0, 0.0], [0.25, 0.15], [0.5, 0.15]],
            }],
        };
        let scene = profiles_scene(&profiles, &plan(4));
        let entity = &scene.entities[0];
        assert_eq!(entity.id, "profiles/leg1");
        let xyz = |p: &fg::Point3| [p.x, p.y, p.z];
        let near = |a: [f64; 3], b: [f64; 3]| a.iter().zip(b).all(|(a, b)| (a - b).abs() < 1e-12);
        // The profile's middle sample 0.25 m along (0.6, 0.8) from the start foothold.
        assert!(near(xyz(&entity.lines[0].points[1]), [1.15, 1.2, 0.15]));
        // The trapezoid: up at K1 = 2 by H1 = 0.2 (0.1 m along), level to 0.05 m before the
        // end (H2 / K2), down to the end foothold's 0.15 m.
        let corners: Vec<[f64; 3]> = entity.lines[1].points.iter().map(xyz).collect();
        let expected = [
            [1.0, 1.0, 0.0],
            [1.06, 1.08, 0.2],
            [1.27, 1.36, 0.2],
            [1.3, 1.4, 0.15],
        ];
        for (c, e) in corners.iter().zip(expected) {
            assert!(near(*c, e), "{corners:?}");
        }
    }

    #[test]
    fn profiles_are_drawn_only_with_their_step_s_plan() {
        let mut views = Views::default();
        let profiles = TerrainProfiles {
            header: Header::new(Time::from_nanos(8), 1, GROUND_FRAME),
            step_index: 4,
            legs: vec![],
        };
        let sample =
            |m: &TerrainProfiles| (messages::encoding::<TerrainProfiles>(), messages::encode(m));
        let (encoding, payload) = sample(&profiles);
        assert!(views.of(&encoding, &payload).is_empty(), "no plan yet");
        let plan = plan(4);
        let plan_views = views.of(&messages::encoding::<StepPlan>(), &messages::encode(&plan));
        assert_eq!(plan_views.len(), 1);
        assert_eq!(plan_views[0].topic, PLAN_TOPIC);
        assert_eq!(views.of(&encoding, &payload)[0].topic, PROFILES_TOPIC);
        let other_step = TerrainProfiles {
            step_index: 5,
            ..profiles
        };
        let (encoding, payload) = sample(&other_step);
        assert!(views.of(&encoding, &payload).is_empty(), "another step's");
    }

    #[test]
    fn footholds_are_coloured_from_least_to_most_cost_and_the_chosen_is_marked() {
        let footholds = Footholds {
            header: Header::new(Time::from_nanos(9), 1, GROUND_FRAME),
            step_index: 2,
            legs: vec![LegFootholds {
                leg: 3,
                search_centre_m: [0.0, 0.0, 0.0],
                candidates_m: vec![[0.1, 0.0, 0.0], [0.2, 0.0, 0.0], [0.3, 0.0, 0.0]],
                candidate_costs: vec![1.0, 3.0, 2.0],
                chosen_m: [0.1, 0.0, 0.0],
            }],
        };
        let scene = footholds_scene(&footholds);
        let spheres = &scene.entities[0].spheres;
        // Three candidates, the chosen and the search centre.
        assert_eq!(spheres.len(), 5);
        let red = |k: usize| spheres[k].color.unwrap().r;
        assert_eq!([red(0), red(1), red(2)], [0.0, 1.0, 0.5]);
        assert_eq!(spheres[3].color, Some(PLAN_COLOUR));
    }

    #[test]
    fn views_are_foxglove_protobuf_that_decodes_back() {
        let mut views = Views::default();
        let (encoding, payload) = crate::testing::robot_state_sample();
        let made = views.of(&encoding, &payload);
        assert_eq!(
            made.iter().map(|v| v.topic).collect::<Vec<_>>(),
            [TF_TOPIC, SUPPORT_TOPIC]
        );
        let transform = fg::FrameTransform::decode(made[0].message.encode().as_slice()).unwrap();
        assert_eq!(transform.child_frame_id, BODY_FRAME);
        assert_eq!(
            transform.translation,
            Some(fg::Vector3 {
                x: 1.0,
                y: 2.0,
                z: 0.8
            })
        );
        let support = fg::SceneUpdate::decode(made[1].message.encode().as_slice()).unwrap();
        assert_eq!(Some(&support), made[1].message.scene());
        assert_eq!(made[1].message.schema().name, "foxglove.SceneUpdate");
        // A sample that is not a message it knows has no view.
        assert!(views
            .of("application/json;hexapod.RobotState", b"{}")
            .is_empty());
        assert!(views.of("text/plain", b"hello").is_empty());
    }
}
