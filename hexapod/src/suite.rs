//! `hexapod suite`: the whole stack walking many seeded terrains, one `hexapod sim` (every
//! process of the stack apart, as deployed) after another, and how often it gets there.
//!
//! For each case it writes the terrain (`DIR/terrains/NN-family.asc`, walked again alone with
//! the `replay` command the summary gives), the walk's report and log (`DIR/runs/`), and at the
//! end the table and `DIR/summary.json`: the success rate, each failure cause counted, and every
//! run with its report's figures.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use hexapod_model::config::{ConfigSet, TRUTH_PRESETS};
use hexapod_terrain::suite::{case, Case, Family};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::{json, Value};

#[derive(Debug, Args)]
pub struct SuiteArgs {
    /// How many terrains: case k is family k mod 6 (stairs, obstacles, rough-hills, slope,
    /// mixture, occluded), its parameters drawn from the seed and k.
    #[arg(long, default_value_t = 50)]
    pub count: usize,
    /// The suite's seed: the same seed and case number make the same terrain.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Walk only the cases of these families (repeatable).
    #[arg(long = "family", value_parser = clap::builder::PossibleValuesParser::new(FAMILY_NAMES))]
    pub families: Vec<String>,
    /// The true robot of every walk, as `hexapod sim --truth` [default: sim.toml's `[truth]`].
    #[arg(long, value_parser = clap::builder::PossibleValuesParser::new(TRUTH_PRESETS))]
    pub truth: Option<String>,
    /// Walk this far on every terrain instead of its own distance (3 m, the stairs their whole
    /// flight), metres.
    #[arg(long)]
    pub goal_distance: Option<f64>,
    /// Where the terrains, the runs and summary.json go.
    #[arg(long, default_value = "suite")]
    pub out: PathBuf,
    /// The control cycle rate of every walk, as `hexapod sim --cycle-hz`.
    #[arg(long, default_value_t = 1000.0)]
    pub cycle_hz: f64,
    /// Simulated seconds per wall-clock second in every walk, as `hexapod sim --time-scale`.
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
}

const FAMILY_NAMES: [&str; 6] = [
    "stairs",
    "obstacles",
    "rough-hills",
    "slope",
    "mixture",
    "occluded",
];

/// A run's counts that say something was violated (the paper's claims and the world's own
/// checks); any of them fails the run even when it reached its goal.
const VIOLATIONS: [&str; 5] = [
    "margin_dips",
    "edge_touchdowns",
    "collisions",
    "penetrations",
    "screw_violations",
];

/// What ended a run short of its goal, from its report's `failure`, as the summary counts it.
pub fn failure_cause(report: &Value) -> &'static str {
    let reached = report["reached_goal"] == Value::Bool(true);
    let Some(failure) = report["failure"].as_str() else {
        return if reached { "none" } else { "step limit" };
    };
    if failure.starts_with("servo: standing up") {
        "stand-up refused"
    } else if failure.starts_with("servo:") {
        "servo fault"
    } else if failure.starts_with("sim:") && failure.contains("falls") {
        "fell"
    } else if failure.starts_with("sim:") {
        "simulator"
    } else if failure.starts_with("no step completed") {
        "no plan"
    } else if failure.starts_with("no headway") {
        "no headway"
    } else if failure.starts_with("stopped by") {
        "interrupted"
    } else {
        "process lost"
    }
}

/// One run's row of the summary: the case, its replay command, and its report's figures.
fn run_row(case: &Case, terrain: &Path, report: &Value, d_stab_m: f64) -> Value {
    let violated: Vec<&str> = VIOLATIONS
        .iter()
        .copied()
        .filter(|k| report[*k].as_u64().unwrap_or(0) > 0)
        .collect();
    let reached = report["reached_goal"] == Value::Bool(true);
    let min_margin_m = report["min_stability_margin_m"].as_f64();
    let slid_m: Vec<f64> = report["slid_m"]
        .as_array()
        .map_or(vec![], |a| a.iter().filter_map(Value::as_f64).collect());
    // A run that cannot go on stops on six feet (or still on its stand, the stand-up refused),
    // never having tipped, and says why.
    let failed_safely = !reached
        && report["failure"].is_string()
        && min_margin_m.is_none_or(|m| m >= 0.0)
        && (report["final_contacts"] == json!([true, true, true, true, true, true])
            || report["final_on_stand"] == true);
    let s = case.start;
    json!({
        "index": case.index,
        "family": case.family.name(),
        "terrain": case.description,
        "terrain_file": terrain,
        "start": [s.x_m, s.y_m, s.yaw_rad.to_degrees()],
        "goal_distance_m": s.goal_distance_m,
        "replay": format!(
            "hexapod sim --terrain {} --start {:.3},{:.3},{:.1} --goal-distance {:.2}",
            terrain.display(), s.x_m, s.y_m, s.yaw_rad.to_degrees(), s.goal_distance_m
        ),
        "success": reached && violated.is_empty(),
        "reached": reached,
        "violated": violated,
        "failed_safely": failed_safely,
        "failure_cause": failure_cause(report),
        "failure": report["failure"],
        "steps": report["steps"],
        "distance_m": report["distance_m"],
        "min_stability_margin_m": min_margin_m,
        "min_planned_margin_m": report["min_planned_margin_m"],
        "below_d_stab": min_margin_m.is_some_and(|m| m < d_stab_m),
        "collisions": report["collisions"],
        "penetrations": report["penetrations"],
        "slips": report["slips"],
        "slid_m": slid_m.iter().sum::<f64>(),
        "most_slid_by_a_foot_m": slid_m.iter().copied().fold(0.0, f64::max),
        "edge_touchdowns": report["edge_touchdowns"],
        "margin_dips": report["margin_dips"],
        "screw_violations": report["screw_violations"],
        "stood_up_s": report["stood_up_s"],
        "duration_s": report["duration_s"],
        "wall_s": report["wall_s"],
    })
}

/// The totals over the runs: the success rate and each failure cause counted.
fn totals(runs: &[Value]) -> Value {
    let count = runs.len();
    let successes = runs.iter().filter(|r| r["success"] == true).count();
    let mut causes: BTreeMap<String, usize> = BTreeMap::new();
    for r in runs.iter().filter(|r| r["success"] != true) {
        let cause = if r["reached"] == true {
            format!(
                "violated: {}",
                r["violated"].as_array().map_or(String::new(), |v| {
                    v.iter()
                        .filter_map(Value::as_str)
                        .collect::<Vec<_>>()
                        .join(", ")
                })
            )
        } else {
            r["failure_cause"].as_str().unwrap_or("unknown").to_string()
        };
        *causes.entry(cause).or_default() += 1;
    }
    let mut by_family: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    for r in runs {
        let e = by_family
            .entry(r["family"].as_str().unwrap_or("?").to_string())
            .or_default();
        e.0 += 1;
        e.1 += usize::from(r["success"] == true);
    }
    let sum = |key: &str| runs.iter().filter_map(|r| r[key].as_u64()).sum::<u64>();
    let least = |key: &str| {
        runs.iter()
            .filter_map(|r| r[key].as_f64())
            .fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.min(x))))
    };
    json!({
        "count": count,
        "successes": successes,
        "success_rate": if count == 0 { 0.0 } else { successes as f64 / count as f64 },
        "failure_causes": causes,
        "by_family": by_family
            .into_iter()
            .map(|(f, (n, ok))| (f, json!({"runs": n, "successes": ok})))
            .collect::<serde_json::Map<_, _>>(),
        "unsafe_failures": runs
            .iter()
            .filter(|r| r["reached"] != true && r["failed_safely"] != true)
            .count(),
        "least_measured_margin_m": least("min_stability_margin_m"),
        "least_planned_margin_m": least("min_planned_margin_m"),
        "collisions": sum("collisions"),
        "penetrations": sum("penetrations"),
        "slips": sum("slips"),
        "slid_m": runs.iter().filter_map(|r| r["slid_m"].as_f64()).sum::<f64>(),
        "most_slid_by_a_foot_m": runs
            .iter()
            .filter_map(|r| r["most_slid_by_a_foot_m"].as_f64())
            .fold(0.0, f64::max),
        "edge_touchdowns": sum("edge_touchdowns"),
        "margin_dips": sum("margin_dips"),
        "screw_violations": sum("screw_violations"),
    })
}

/// The table printed at the end, a row per run and the totals.
fn table(runs: &[Value], totals: &Value) -> String {
    let mut out = format!(
        "{:>3} {:<12} {:<7} {:>5} {:>6} {:>7} {:>7} {:>4} {:>4} {:>5} {:>7}  {}\n",
        "#",
        "family",
        "result",
        "steps",
        "dist",
        "margin",
        "planned",
        "coll",
        "pen",
        "slips",
        "slid_mm",
        "terrain; failure"
    );
    let f = |v: &Value| v.as_f64().map_or("-".into(), |x| format!("{x:.3}"));
    for r in runs {
        let result = if r["success"] == true {
            "ok"
        } else if r["reached"] == true {
            "violated"
        } else {
            "failed"
        };
        let failure = r["failure"]
            .as_str()
            .map(|f| format!("; {f}"))
            .unwrap_or_default();
        out += &format!(
            "{:>3} {:<12} {:<7} {:>5} {:>6.2} {:>7} {:>7} {:>4} {:>4} {:>5} {:>7.1}  {}{}\n",
            r["index"],
            r["family"].as_str().unwrap_or("?"),
            result,
            r["steps"].as_u64().unwrap_or(0),
            r["distance_m"].as_f64().unwrap_or(f64::NAN),
            f(&r["min_stability_margin_m"]),
            f(&r["min_planned_margin_m"]),
            r["collisions"].as_u64().unwrap_or(0),
            r["penetrations"].as_u64().unwrap_or(0),
            r["slips"].as_u64().unwrap_or(0),
            1e3 * r["slid_m"].as_f64().unwrap_or(0.0),
            r["terrain"].as_str().unwrap_or(""),
            failure
        );
    }
    out += &format!(
        "{} of {} reached their goal with nothing violated ({:.0}%); failures: {}; unsafe failures: {}\n",
        totals["successes"],
        totals["count"],
        100.0 * totals["success_rate"].as_f64().unwrap_or(0.0),
        totals["failure_causes"],
        totals["unsafe_failures"]
    );
    out
}

pub fn run(set: &ConfigSet, config_dir: &Path, args: &SuiteArgs) -> Result<Value> {
    if let Some(d) = args.goal_distance {
        if !(d.is_finite() && d > 0.0) {
            bail!("--goal-distance must be a positive number of metres");
        }
    }
    let families: Vec<Family> = args
        .families
        .iter()
        .filter_map(|name| Family::from_name(name))
        .collect();
    let indices: Vec<usize> = (0..args.count)
        .filter(|k| families.is_empty() || families.contains(&Family::of_case(*k)))
        .collect();
    let terrains = args.out.join("terrains");
    let runs_dir = args.out.join("runs");
    for dir in [&terrains, &runs_dir] {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let exe = std::env::current_exe().context("the hexapod binary")?;
    let d_stab_m = set.planner.program.stability_margin_m;
    let bar = ProgressBar::new(indices.len() as u64).with_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} terrains, {elapsed} ({eta} left) {msg}")
            .expect("a valid template"),
    );
    let began = Instant::now();
    let mut runs = Vec::new();
    let mut interrupted = false;
    for &k in &indices {
        let mut case = case(args.seed, k).with_context(|| format!("terrain {k}"))?;
        if let Some(d) = args.goal_distance {
            case.start.goal_distance_m = d;
        }
        let name = format!("{k:02}-{}", case.family.name());
        bar.set_message(format!("{name}: {}", case.description));
        let terrain = terrains.join(format!("{name}.asc"));
        std::fs::write(&terrain, case.terrain.to_asc())
            .with_context(|| format!("cannot write {}", terrain.display()))?;
        let report_path = runs_dir.join(format!("{name}.json"));
        let log_path = runs_dir.join(format!("{name}.log"));
        let log = std::fs::File::create(&log_path)
            .with_context(|| format!("cannot write {}", log_path.display()))?;
        let s = case.start;
        let mut command = Command::new(&exe);
        command
            .arg("sim")
            .arg("--config-dir")
            .arg(config_dir)
            .arg("--terrain")
            .arg(&terrain)
            .arg(format!(
                "--start={},{},{}",
                s.x_m,
                s.y_m,
                s.yaw_rad.to_degrees()
            ))
            .arg(format!("--goal-distance={}", s.goal_distance_m))
            .arg(format!("--cycle-hz={}", args.cycle_hz))
            .arg(format!("--time-scale={}", args.time_scale))
            .args(["--hub-listen", "tcp/127.0.0.1:0", "--report"])
            .arg(&report_path)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log);
        if let Some(truth) = &args.truth {
            command.arg(format!("--truth={truth}"));
        }
        let status = command
            .status()
            .with_context(|| format!("cannot run {}", exe.display()))?;
        let report: Value = std::fs::read_to_string(&report_path)
            .ok()
            .and_then(|text| serde_json::from_str(&text).ok())
            .unwrap_or_else(|| {
                json!({
                    "reached_goal": false,
                    "failure": format!("hexapod sim wrote no report ({status}); see {}", log_path.display()),
                })
            });
        let row = run_row(&case, &terrain, &report, d_stab_m);
        let line = format!(
            "{name}: {} ({})",
            if row["success"] == true {
                "ok"
            } else {
                "FAILED"
            },
            row["failure"].as_str().unwrap_or(&case.description)
        );
        // Without a terminal the bar is hidden, and so is what it prints.
        if bar.is_hidden() {
            eprintln!("{line}");
        } else {
            bar.println(line);
        }
        runs.push(row);
        bar.inc(1);
        // The walk stopped by a signal: so is the suite, with what it has.
        if matches!(status.code(), Some(130 | 143)) {
            interrupted = true;
            break;
        }
    }
    bar.finish_and_clear();
    let totals = totals(&runs);
    print!("{}", table(&runs, &totals));
    let summary = json!({
        "seed": args.seed,
        "truth": args
            .truth
            .as_deref()
            .or(set.sim.truth.preset_name())
            .unwrap_or("sim.toml's [truth]"),
        "d_stab_m": d_stab_m,
        "interrupted": interrupted,
        "wall_s": began.elapsed().as_secs_f64(),
        "success_rate": totals["success_rate"],
        "totals": totals,
        "runs": runs,
    });
    let path = args.out.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    eprintln!(
        "suite: {} and the terrains in {}",
        path.display(),
        args.out.display()
    );
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failures_are_counted_by_cause_and_a_violation_fails_a_run_that_got_there() {
        let c = case(1, 0).unwrap();
        let file = Path::new("t.asc");
        let ok = json!({"reached_goal": true, "failure": null, "min_stability_margin_m": 0.134,
            "margin_dips": 0, "collisions": 0, "penetrations": 0, "edge_touchdowns": 0,
            "screw_violations": 0, "slips": 3, "slid_m": [0.001, 0.0, 0.004, 0.0, 0.0, 0.002],
            "final_contacts": [true, true, true, true, true, true]});
        let mut dipped = ok.clone();
        dipped["margin_dips"] = json!(1);
        let stalled = json!({"reached_goal": false, "failure": "no step completed for 90 s",
            "min_stability_margin_m": 0.13, "final_contacts": [true, true, true, true, true, true]});
        let fell = json!({"reached_goal": false, "failure": "sim: only 2 feet on the ground (legs [1, 2]): the robot falls",
            "min_stability_margin_m": -0.2, "final_contacts": [true, true, false, false, false, false]});
        let refused = json!({"reached_goal": false, "failure": "servo: standing up: leg 4 found no ground within 0.195 m below its foot",
            "final_contacts": [false, false, false, false, false, false], "final_on_stand": true});
        let runs: Vec<Value> = [&ok, &dipped, &stalled, &fell, &refused]
            .iter()
            .map(|r| run_row(&c, file, r, 0.125))
            .collect();
        assert_eq!(runs[0]["success"], true);
        assert_eq!(runs[1]["success"], false);
        assert_eq!(runs[1]["violated"], json!(["margin_dips"]));
        assert_eq!(runs[2]["failed_safely"], true);
        assert_eq!(runs[3]["failed_safely"], false);
        let t = totals(&runs);
        assert_eq!(t["success_rate"], 0.2);
        assert_eq!(
            t["failure_causes"],
            json!({"violated: margin_dips": 1, "no plan": 1, "fell": 1, "stand-up refused": 1})
        );
        // The stand-up refused leaves the robot on its stand: safe; the fall is not.
        assert_eq!(runs[4]["failed_safely"], true);
        assert_eq!(t["unsafe_failures"], 1);
        assert_eq!(t["least_measured_margin_m"], -0.2);
        assert_eq!(t["slips"], 6);
        // Two runs slid 7 mm each, the most by one foot 4 mm.
        assert!((t["slid_m"].as_f64().unwrap() - 0.014).abs() < 1e-12, "{t}");
        assert_eq!(t["most_slid_by_a_foot_m"], 0.004);
        let text = table(&runs, &t);
        assert!(text.contains("1 of 5 reached their goal"), "{text}");
        assert!(runs[0]["replay"]
            .as_str()
            .unwrap()
            .starts_with("hexapod sim --terrain t.asc --start 1.000,"));
    }
}
