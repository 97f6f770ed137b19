//! `hexapod map`: the simulated camera and the mapper offline, with the map's errors.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use hexapod_model::config::ConfigSet;
use hexapod_model::messages;
use hexapod_model::{BodyPose, RobotModel, YawPitchRoll};
use hexapod_perception::evaluate::map_errors;
use hexapod_perception::Mapper;
use hexapod_sim::DepthCamera;
use hexapod_terrain::HeightField;
use nalgebra::Vector3;
use serde_json::{json, Value};

#[derive(Debug, clap::Args)]
pub struct MapArgs {
    /// Terrain file (.asc).
    #[arg(long)]
    pub terrain: PathBuf,
    /// Body path X0,Y0:X1,Y1 in metres [default: from 1 m in from the low-x edge, 2 m along x,
    /// centred in y].
    #[arg(long)]
    pub path: Option<String>,
    /// Clouds along the path.
    #[arg(long, default_value_t = 20)]
    pub frames: usize,
    /// Depth noise standard deviation [default: sim.toml's].
    #[arg(long)]
    pub noise_m: Option<f64>,
    /// Where to write the final map (the elevation map's JSON view, a `foxglove.Grid`).
    #[arg(long)]
    pub out: PathBuf,
}

/// `N` comma-separated finite numbers, as the form `shape` (e.g. `X,Y`) says.
pub(crate) fn parse_numbers<const N: usize>(text: &str, shape: &str) -> Result<[f64; N]> {
    hexapod_node::process::parse_numbers(text, shape).map_err(anyhow::Error::msg)
}

pub(crate) fn parse_point(text: &str) -> Result<(f64, f64)> {
    let [x, y] = parse_numbers(text, "X,Y")?;
    Ok((x, y))
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

#[allow(clippy::too_many_arguments)]
/// The mapper after the camera has looked from every one of `frames` body poses evenly along the
/// straight path from `from` to `to` (body at `height` above the terrain, facing along the
/// path), and the time of each update in milliseconds.
pub fn map_along(
    set: &ConfigSet,
    terrain: &HeightField,
    camera: &DepthCamera,
    height: f64,
    from: (f64, f64),
    to: (f64, f64),
    frames: usize,
    fixed_ground_m: Option<f64>,
) -> Result<(Mapper, Vec<f64>)> {
    let ((x0, y0), (x1, y1)) = (from, to);
    let yaw = (y1 - y0).atan2(x1 - x0);
    let mut mapper = Mapper::from_config(&set.perception, x1, y1)?;
    let mut update_ms = Vec::with_capacity(frames);
    let period_ns = (1e9 / set.sim.camera.rate_hz) as u64;
    for k in 0..frames {
        let s = if frames > 1 {
            k as f64 / (frames - 1) as f64
        } else {
            0.0
        };
        let (x, y) = (x0 + (x1 - x0) * s, y0 + (y1 - y0) * s);
        // With a fixed ground height the camera may look in from beyond the terrain's edge.
        let ground = match fixed_ground_m {
            Some(z) => z,
            None => terrain
                .height_at(x, y)
                .with_context(|| format!("path point ({x:.2}, {y:.2}) is off the terrain"))?,
        };
        let body = BodyPose::new(
            Vector3::new(x, y, ground + height),
            YawPitchRoll::new(yaw, 0.0, 0.0),
        );
        let stamp = 1_000_000_000 + k as u64 * period_ns;
        mapper.poses.push(stamp, body);
        // What the stack fuses: the camera's depth image through its calibration.
        let frame = camera.render(terrain, &body, stamp, k as u64);
        let (image, calibration) = (camera.image(&frame), camera.calibration(&frame));
        let started = Instant::now();
        if let Err(e) = mapper.fuse_depth_image(&image, Some(&calibration), &camera.mount) {
            eprintln!("warning: {e}");
        }
        update_ms.push(started.elapsed().as_secs_f64() * 1e3);
    }
    Ok((mapper, update_ms))
}

/// Run the camera and the mapper along the path; write the map; return the JSON report.
pub fn run(set: &ConfigSet, terrain: &HeightField, args: &MapArgs) -> Result<Value> {
    if args.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let (tx0, _, ty0, ty1) = terrain.extent_m();
    let ((x0, y0), (x1, y1)) = match &args.path {
        Some(p) => {
            let (a, b) = p
                .split_once(':')
                .with_context(|| format!("--path `{p}` is not X0,Y0:X1,Y1"))?;
            (parse_point(a)?, parse_point(b)?)
        }
        None => {
            let yc = (ty0 + ty1) / 2.0;
            ((tx0 + 1.0, yc), (tx0 + 3.0, yc))
        }
    };
    let model = RobotModel::from_config(&set.robot).context("robot model")?;
    let height = model.standstill_height_m();
    let mut camera =
        DepthCamera::from_config(&set.sim.camera, &set.robot.camera, set.sim.terrain.seed);
    if let Some(noise) = args.noise_m {
        if !(noise.is_finite() && noise >= 0.0) {
            bail!("--noise-m must be zero or positive, got {noise}");
        }
        camera.depth_noise_m = noise;
    }
    let (mapper, mut update_ms) = map_along(
        set,
        terrain,
        &camera,
        height,
        (x0, y0),
        (x1, y1),
        args.frames,
        None,
    )?;
    let period_ns = (1e9 / set.sim.camera.rate_hz) as u64;
    let errors = map_errors(&mapper.map, |x, y| terrain.height_at(x, y));
    let message = mapper
        .map
        .to_message(1_000_000_000 + args.frames as u64 * period_ns, 0);
    std::fs::write(&args.out, messages::encode_json(&message))
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    update_ms.sort_by(f64::total_cmp);
    let c = mapper.counters;
    eprintln!(
        "{} depth images fused, {} points fused, {} deferred, {} invalid, {} outside the map",
        c.depth_fused, c.points_fused, c.points_deferred, c.points_invalid, c.points_outside_map
    );
    Ok(json!({
        "rms_error_m": errors.rms_error_m,
        "max_abs_error_m": errors.max_abs_error_m,
        "coverage": errors.coverage,
        "update_ms": { "p50": percentile(&update_ms, 0.5), "p99": percentile(&update_ms, 0.99) },
    }))
}
