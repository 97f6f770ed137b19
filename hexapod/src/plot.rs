//! `hexapod plot RUN.mcap -o DIR` (and `hexapod sim --plots DIR`): PNG figures of a recorded
//! walk like the paper's: the body COG over time with its lateral and vertical displacement
//! (Figs. 9, 10), the legs in side view over the terrain profile, each leg's screw lengths with
//! their bounds (Fig. 12), and the stability margin with the D_stab line (Fig. 13).
//!
//! The series are [`hexapod_recording::series`]'s: the simulator's ground truth when the
//! recording has it, else the servo's robot state (a real robot); the terrain profile from the
//! last elevation map.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use hexapod_planner::TerrainMap;
use plotters::prelude::*;

use hexapod_recording::series::Series;

const SIZE: (u32, u32) = (1200, 800);
const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

fn register_font() {
    // Bundled, so that the figures need no system fonts.
    let _ =
        plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
}

fn range(values: impl Iterator<Item = f64>, pad_fraction: f64) -> std::ops::Range<f64> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return 0.0..1.0;
    }
    let pad = ((hi - lo) * pad_fraction).max(1e-3);
    lo - pad..hi + pad
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

/// One panel of lines over time (or any x): `(label, points)`; horizontal lines `(label, y)`.
fn panel(
    area: &Area,
    title: &str,
    x_label: &str,
    y_label: &str,
    lines: &[(String, Vec<(f64, f64)>)],
    levels: &[(String, f64)],
) -> Result<()> {
    let xs = range(lines.iter().flat_map(|(_, p)| p.iter().map(|q| q.0)), 0.0);
    let ys = range(
        lines
            .iter()
            .flat_map(|(_, p)| p.iter().map(|q| q.1))
            .chain(levels.iter().map(|l| l.1)),
        0.08,
    );
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 22))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(xs.clone(), ys)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    for (k, (label, points)) in lines.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(
                points.iter().copied(),
                colour.stroke_width(2),
            ))
            .map_err(|e| anyhow::anyhow!("{e}"))?
            .label(label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
    }
    for (label, y) in levels {
        chart
            .draw_series(LineSeries::new(
                [(xs.start, *y), (xs.end, *y)],
                BLACK.stroke_width(1),
            ))
            .map_err(|e| anyhow::anyhow!("{e}"))?
            .label(label.as_str())
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

fn over_time(series: &Series, value: impl Fn(usize) -> f64) -> Vec<(f64, f64)> {
    (0..series.t_s.len())
        .map(|i| (series.t_s[i], value(i)))
        .collect()
}

/// The measured margins as steps: each held until the next sample, so that a support change
/// is a vertical stroke between two measured values and nothing is drawn that was not measured
/// (a line through them would slope across the change; the samples on the stand, before the
/// stand-up, are no support's and are not in `margins`). No support at all (a fall) reads
/// -1 m: drawn at -0.1 m, below every real margin, so as not to squash the figure.
fn margin_steps(margins: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut points = Vec::with_capacity(2 * margins.len());
    for (k, &(t_s, margin_m)) in margins.iter().enumerate() {
        let margin_m = margin_m.max(-0.1);
        if k > 0 {
            points.push((t_s, points.last().map_or(margin_m, |p: &(f64, f64)| p.1)));
        }
        points.push((t_s, margin_m));
    }
    points
}

fn figure(
    path: &Path,
    rows: usize,
    columns: usize,
    draw: impl Fn(&[Area]) -> Result<()>,
) -> Result<()> {
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
    let areas = root.split_evenly((rows, columns));
    draw(&areas)?;
    root.present()
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(())
}

/// Write the four figures into `dir`; their paths.
pub fn plot(
    series: &Series,
    map: Option<&TerrainMap>,
    screw_bounds_m: ([f64; 3], [f64; 3]),
    stability_margin_m: f64,
    dir: &Path,
) -> Result<Vec<PathBuf>> {
    register_font();
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let source = if series.truth {
        "ground truth"
    } else {
        "robot state"
    };
    let mut written = Vec::new();

    // Figs. 9, 10: the COG path, and its lateral and vertical displacement over time.
    let path = dir.join("body_cog.png");
    let start = series.body_m[0];
    figure(&path, 3, 1, |a| {
        panel(
            &a[0],
            &format!("Body COG: forward ({source})"),
            "time (s)",
            "x (m)",
            &[("x".into(), over_time(series, |i| series.body_m[i][0]))],
            &[],
        )?;
        panel(
            &a[1],
            "Lateral displacement",
            "time (s)",
            "y - y0 (m)",
            &[(
                "y".into(),
                over_time(series, |i| series.body_m[i][1] - start[1]),
            )],
            &[],
        )?;
        panel(
            &a[2],
            "Vertical displacement",
            "time (s)",
            "z - z0 (m)",
            &[(
                "z".into(),
                over_time(series, |i| series.body_m[i][2] - start[2]),
            )],
            &[],
        )
    })?;
    written.push(path);

    // Legs in side view over the terrain profile (ground truth feet only).
    if !series.feet_m.is_empty() {
        let path = dir.join("legs_side_view.png");
        figure(&path, 2, 1, |a| {
            for (side, (name, legs)) in [("left", [0usize, 1, 2]), ("right", [5, 4, 3])]
                .into_iter()
                .enumerate()
            {
                let mut lines: Vec<(String, Vec<(f64, f64)>)> = legs
                    .iter()
                    .map(|&l| {
                        (
                            format!("leg {}", l + 1),
                            series.feet_m.iter().map(|f| (f[l][0], f[l][2])).collect(),
                        )
                    })
                    .collect();
                if let Some(map) = map {
                    let y = series.feet_m.iter().map(|f| f[legs[0]][1]).sum::<f64>()
                        / series.feet_m.len() as f64;
                    let xs = range(lines.iter().flat_map(|(_, p)| p.iter().map(|q| q.0)), 0.0);
                    let n = 400;
                    let profile: Vec<(f64, f64)> = (0..=n)
                        .filter_map(|i| {
                            let x = xs.start + (xs.end - xs.start) * i as f64 / n as f64;
                            map.height_at(x, y).map(|z| (x, z))
                        })
                        .collect();
                    if !profile.is_empty() {
                        lines.push((format!("mapped terrain at y = {y:.2} m"), profile));
                    }
                }
                panel(
                    &a[side],
                    &format!("Feet of the {name} legs, side view ({source})"),
                    "x (m)",
                    "z (m)",
                    &lines,
                    &[],
                )?;
            }
            Ok(())
        })?;
        written.push(path);
    }

    // Fig. 12: the screw lengths of each leg with their bounds (each distinct bound once).
    let mut bounds: Vec<(String, f64)> = Vec::new();
    for (name, values) in [("min", screw_bounds_m.0), ("max", screw_bounds_m.1)] {
        for (k, v) in values.iter().enumerate() {
            if !bounds.iter().any(|(_, b)| (b - v).abs() < 1e-9) {
                bounds.push((format!("L{} {name}", k + 1), *v));
            }
        }
    }
    let path = dir.join("screw_lengths.png");
    figure(&path, 3, 2, |a| {
        for (leg, area) in a.iter().enumerate().take(6) {
            let lines: Vec<(String, Vec<(f64, f64)>)> = (0..3)
                .map(|k| {
                    (
                        format!("L{}", k + 1),
                        over_time(series, |i| series.screws_m[i][leg][k]),
                    )
                })
                .collect();
            panel(
                area,
                &format!("Leg {} screws", leg + 1),
                "time (s)",
                "length (m)",
                &lines,
                &bounds,
            )?;
        }
        Ok(())
    })?;
    written.push(path);

    // Fig. 13: the stability margin with the D_stab line.
    if !series.margin_m.is_empty() {
        let path = dir.join("stability_margin.png");
        figure(&path, 1, 1, |a| {
            panel(
                &a[0],
                "Stability margin of the COG over the support polygon (ground truth)",
                "time (s)",
                "margin (m)",
                &[("margin".into(), margin_steps(&series.margin_m))],
                &[("D_stab".into(), stability_margin_m)],
            )
        })?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Width and height from a PNG's IHDR chunk, read independently of the encoder.
    fn png_size(path: &Path) -> (u32, u32) {
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
        assert_eq!(&bytes[12..16], b"IHDR");
        let be = |i: usize| u32::from_be_bytes(bytes[i..i + 4].try_into().unwrap());
        (be(16), be(20))
    }

    #[test]
    fn the_margin_is_drawn_as_measured_steps() {
        // 0.30 m on six feet, then 0.14 m once the support changes to three at t = 1 s, then
        // 0.16 m: steps through those values and no others, upright at the samples' times.
        let margins = [
            (0.0, 0.30),
            (0.5, 0.30),
            (1.0, 0.14),
            (1.5, 0.16),
            (2.0, -1.0),
        ];
        assert_eq!(
            margin_steps(&margins),
            [
                (0.0, 0.30),
                (0.5, 0.30),
                (0.5, 0.30),
                (1.0, 0.30),
                (1.0, 0.14),
                (1.5, 0.14),
                (1.5, 0.16),
                (2.0, 0.16),
                (2.0, -0.1),
            ]
        );
        assert!(margin_steps(&[]).is_empty());
    }

    #[test]
    fn a_walk_gives_the_four_figures_and_a_state_only_walk_two() {
        let n = 200;
        let t_s: Vec<f64> = (0..n).map(|i| i as f64 * 0.05).collect();
        let truth = Series {
            body_m: t_s
                .iter()
                .map(|t| [1.0 + 0.05 * t, 0.01 * t.sin(), 0.8])
                .collect(),
            feet_m: t_s
                .iter()
                .map(|t| [[1.5 + 0.05 * t, 0.3, 0.0]; 6])
                .collect(),
            screws_m: t_s
                .iter()
                .map(|t| [[0.85 + 0.02 * t.sin(); 3]; 6])
                .collect(),
            margin_m: t_s.iter().map(|t| (*t, 0.15 + 0.02 * t.cos())).collect(),
            t_s: t_s.clone(),
            truth: true,
        };
        let dir = std::env::temp_dir().join(format!("hexapod-plot-test-{}", std::process::id()));
        let bounds = ([0.7, 0.7, 0.7], [1.1, 1.1, 1.1]);
        let written = plot(&truth, None, bounds, 0.125, &dir).unwrap();
        let names: Vec<_> = written
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "body_cog.png",
                "legs_side_view.png",
                "screw_lengths.png",
                "stability_margin.png"
            ]
        );
        for path in &written {
            assert_eq!(png_size(path), SIZE, "{}", path.display());
        }
        // From robot states: no world feet, no margin, so two figures.
        let state = Series {
            feet_m: Vec::new(),
            margin_m: Vec::new(),
            truth: false,
            ..truth
        };
        let state_dir = dir.join("state");
        assert_eq!(
            plot(&state, None, bounds, 0.125, &state_dir).unwrap().len(),
            2
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
