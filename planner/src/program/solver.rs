//! Assembly into Clarabel's form (minimize 1/2 x'Px + q'x subject to Ax + s = b, s in the
//! cones), one persistent solver whose data is updated in place while the sparsity stays the
//! same, the check of every constraint at the solution, and the JSON export of the program.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use hexapod_model::RobotModel;
use nalgebra::Vector3;
use serde::Serialize;
use thiserror::Error;

use super::affine::Rows;
use super::constraints::{
    ConstraintSet, LiftReserve, ShinClearance, Stability, SwingClearance, Workspace,
};
use super::objective::{objective, Quadratic};
use super::{ProgramInput, ProgramSettings, VARIABLES};

#[derive(Debug, Clone, PartialEq, Error)]
pub enum ProgramError {
    #[error("the step program is infeasible (solver status {status}; {conflict})")]
    Infeasible {
        status: String,
        /// The constraints the solver's certificate of infeasibility rests on.
        conflict: String,
    },
    #[error("the solver failed: {0}")]
    Solver(String),
    #[error("constraint `{family}` row {row} is violated by {violation:.3e} at the solution")]
    Violated {
        family: String,
        row: usize,
        violation: f64,
    },
}

/// The program in Clarabel's form.
#[derive(Debug, Clone)]
pub struct Assembled {
    pub p: CscMatrix<f64>,
    pub q: Vec<f64>,
    pub objective_constant: f64,
    pub a: CscMatrix<f64>,
    pub b: Vec<f64>,
    pub cones: Vec<SupportedConeT<f64>>,
    pub rows: Rows,
    pub quadratic: Quadratic,
}

/// Every constraint family, in row order.
pub fn build_rows(input: &ProgramInput, model: &RobotModel, settings: &ProgramSettings) -> Rows {
    let sets: [&dyn ConstraintSet; 5] = [
        &Stability { model, settings },
        &Workspace { model, settings },
        &LiftReserve(Workspace { model, settings }),
        &SwingClearance,
        &ShinClearance { model, settings },
    ];
    let mut rows = Rows::default();
    for set in sets {
        rows.labelled(set.name(), |rows| set.add_rows(input, rows));
    }
    rows
}

/// Build `P, q, A, b` and the cones.
pub fn assemble(input: &ProgramInput, model: &RobotModel, settings: &ProgramSettings) -> Assembled {
    let rows = build_rows(input, model, settings);
    let quadratic = objective(input, settings);
    // A row for every expression: s = t.x + c, so A = -t and b = c.
    let mut ordered = Vec::with_capacity(rows.row_count());
    ordered.extend(rows.zero.iter());
    ordered.extend(rows.nonneg.iter());
    for cone in &rows.second_order {
        ordered.extend(cone.iter());
    }
    let mut columns: Vec<Vec<(usize, f64)>> = vec![Vec::new(); VARIABLES];
    let mut b = Vec::with_capacity(ordered.len());
    for (r, e) in ordered.iter().enumerate() {
        for &(v, c) in &e.terms {
            match columns[v].last_mut() {
                Some((last, value)) if *last == r => *value -= c,
                _ => columns[v].push((r, -c)),
            }
        }
        b.push(e.constant);
    }
    let a = csc(ordered.len(), &columns);
    let mut p_columns: Vec<Vec<(usize, f64)>> = vec![Vec::new(); VARIABLES];
    for (col, entries) in p_columns.iter_mut().enumerate() {
        for row in 0..=col {
            let v = quadratic.p[row][col];
            if v != 0.0 {
                entries.push((row, v));
            }
        }
    }
    let p = csc(VARIABLES, &p_columns);
    let mut cones = vec![
        SupportedConeT::ZeroConeT(rows.zero.len()),
        SupportedConeT::NonnegativeConeT(rows.nonneg.len()),
    ];
    cones.extend(
        rows.second_order
            .iter()
            .map(|c| SupportedConeT::SecondOrderConeT(c.len())),
    );
    Assembled {
        p,
        q: quadratic.q.clone(),
        objective_constant: quadratic.constant,
        a,
        b,
        cones,
        rows,
        quadratic,
    }
}

/// CSC from per-column `(row, value)` lists whose rows ascend; explicit zeros are kept.
fn csc(m: usize, columns: &[Vec<(usize, f64)>]) -> CscMatrix<f64> {
    let mut colptr = vec![0];
    let (mut rowval, mut nzval) = (Vec::new(), Vec::new());
    for column in columns {
        let mut sorted = column.clone();
        sorted.sort_by_key(|e| e.0);
        for (r, v) in sorted {
            rowval.push(r);
            nzval.push(v);
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(m, columns.len(), colptr, rowval, nzval)
}

impl Assembled {
    /// The worst violation of any constraint at `x` (zero when all hold), and where.
    pub fn worst_violation(&self, x: &[f64]) -> (f64, String, usize) {
        let mut worst = (0.0, String::from("none"), 0);
        let mut note = |v: f64, family: &str, row: usize| {
            if v > worst.0 {
                worst = (v, family.to_string(), row);
            }
        };
        for (k, e) in self.rows.zero.iter().enumerate() {
            note(e.eval(x).abs(), "in_plane", k);
        }
        for (k, e) in self.rows.nonneg.iter().enumerate() {
            note(-e.eval(x), self.rows.label_of(k), k);
        }
        for (k, cone) in self.rows.second_order.iter().enumerate() {
            let s: Vec<f64> = cone.iter().map(|e| e.eval(x)).collect();
            let tail = s[1..].iter().map(|v| v * v).sum::<f64>().sqrt();
            note(tail - s[0], "workspace_ball", k);
        }
        worst
    }
}

impl Assembled {
    /// What a certificate of primal infeasibility `z` (Clarabel's dual variables at a
    /// PrimalInfeasible status: `A'z = 0`, `b'z < 0`, `z` in the dual cones) rests on: the
    /// labelled groups of rows carrying 5 % or more of its weight, largest first. Only those
    /// rows together contradict each other, so they name what made the step impossible.
    pub fn conflict(&self, z: &[f64]) -> String {
        let mut weight: Vec<(String, f64)> = Vec::new();
        let mut add = |label: &str, w: f64| match weight.iter_mut().find(|(l, _)| l == label) {
            Some((_, total)) => *total += w,
            None => weight.push((label.to_string(), w)),
        };
        let (zero, nonneg) = (self.rows.zero.len(), self.rows.nonneg.len());
        for w in z.iter().take(zero) {
            add("swing plane", w.abs());
        }
        for (k, w) in z.iter().skip(zero).take(nonneg).enumerate() {
            add(self.rows.label_of(k), w.abs());
        }
        let mut row = zero + nonneg;
        for (k, cone) in self.rows.second_order.iter().enumerate() {
            let w: f64 = z
                .iter()
                .skip(row)
                .take(cone.len())
                .map(|v| v * v)
                .sum::<f64>();
            let label = self
                .rows
                .cone_labels
                .get(k)
                .map_or("unlabelled", String::as_str);
            add(&format!("{label} ball"), w.sqrt());
            row += cone.len();
        }
        let total: f64 = weight.iter().map(|(_, w)| w).sum();
        if total <= 0.0 || !total.is_finite() {
            return "no certificate".into();
        }
        weight.sort_by(|a, b| b.1.total_cmp(&a.1));
        let named: Vec<String> = weight
            .iter()
            .filter(|(_, w)| *w >= 0.05 * total)
            .map(|(l, w)| format!("{l} {:.0} %", 100.0 * w / total))
            .collect();
        format!("its certificate rests on {}", named.join(", "))
    }
}

/// The solved program.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    pub x: Vec<f64>,
    /// `p_b1..p_b3`.
    pub body_m: [Vector3<f64>; 3],
    /// `p_f1, p_f2` of each swing slot.
    pub waypoints_m: [[Vector3<f64>; 2]; 3],
    pub objective: f64,
    pub status: String,
    pub iterations: u32,
    pub solve_time_s: f64,
    /// Whether the persistent solver took the data in place (no new factorisation set-up).
    pub reused_solver: bool,
}

/// Constraints must hold to this at the solution.
pub const FEASIBILITY_TOLERANCE: f64 = 1e-6;

/// A solver and the shape of the program it was set up for.
struct CachedSolver {
    solver: DefaultSolver<f64>,
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    cones: Vec<SupportedConeT<f64>>,
}

/// One Clarabel solver kept across steps.
pub struct StepProgram {
    settings: DefaultSettings<f64>,
    solver: Option<CachedSolver>,
    /// The last program as solved, for export.
    pub last: Option<(Assembled, Option<Solution>)>,
}

impl Default for StepProgram {
    fn default() -> Self {
        Self::new()
    }
}

impl StepProgram {
    pub fn new() -> Self {
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            // In-place data updates need the problem as given.
            .presolve_enable(false)
            .max_iter(100)
            // The program is in metres throughout, already well scaled: Ruiz equilibration,
            // redone on every data update, cost more than it saved (11 iterations with it, 8
            // without, on the benchmark's stairs step). Iterative refinement of each KKT solve
            // took a third of the solve time and changed no plan over 80 steps on four
            // terrains; the solution is checked row by row against FEASIBILITY_TOLERANCE anyway.
            .equilibrate_enable(false)
            .iterative_refinement_enable(false)
            .build()
            .expect("valid solver settings");
        Self {
            settings,
            solver: None,
            last: None,
        }
    }

    /// Assemble and solve; the solution satisfies every constraint to
    /// [`FEASIBILITY_TOLERANCE`] or an error says which does not.
    pub fn solve(
        &mut self,
        input: &ProgramInput,
        model: &RobotModel,
        settings: &ProgramSettings,
    ) -> Result<Solution, ProgramError> {
        let assembled = assemble(input, model, settings);
        let same_shape = self.solver.as_ref().is_some_and(|c| {
            c.colptr == assembled.a.colptr
                && c.rowval == assembled.a.rowval
                && c.cones == assembled.cones
        });
        let reused_solver = same_shape;
        if same_shape {
            let solver = &mut self.solver.as_mut().expect("checked").solver;
            solver
                .update_q(&assembled.q)
                .and_then(|_| solver.update_A(&assembled.a.nzval))
                .and_then(|_| solver.update_b(&assembled.b))
                .map_err(|e| ProgramError::Solver(e.to_string()))?;
        } else {
            let solver = DefaultSolver::new(
                &assembled.p,
                &assembled.q,
                &assembled.a,
                &assembled.b,
                &assembled.cones,
                self.settings.clone(),
            )
            .map_err(|e| ProgramError::Solver(e.to_string()))?;
            self.solver = Some(CachedSolver {
                solver,
                colptr: assembled.a.colptr.clone(),
                rowval: assembled.a.rowval.clone(),
                cones: assembled.cones.clone(),
            });
        }
        let solver = &mut self.solver.as_mut().expect("set above").solver;
        solver.solve();
        let status = solver.solution.status;
        let status_name = format!("{status:?}");
        let x = solver.solution.x.clone();
        let iterations = solver.solution.iterations;
        let solve_time_s = solver.solution.solve_time;
        let result = match status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                let (violation, family, row) = assembled.worst_violation(&x);
                if violation > FEASIBILITY_TOLERANCE {
                    Err(ProgramError::Violated {
                        family,
                        row,
                        violation,
                    })
                } else {
                    let v = |k: usize| Vector3::new(x[k], x[k + 1], x[k + 2]);
                    Ok(Solution {
                        body_m: [1, 2, 3].map(|j| v(super::body_variable(j))),
                        waypoints_m: [0, 1, 2]
                            .map(|slot| [1, 2].map(|w| v(super::waypoint_variable(slot, w)))),
                        objective: assembled.quadratic.eval(&x),
                        status: status_name.clone(),
                        iterations,
                        solve_time_s,
                        reused_solver,
                        x: x.clone(),
                    })
                }
            }
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                Err(ProgramError::Infeasible {
                    status: status_name.clone(),
                    conflict: assembled.conflict(&solver.solution.z),
                })
            }
            SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => {
                Err(ProgramError::Infeasible {
                    status: status_name.clone(),
                    conflict: "the objective is unbounded below".into(),
                })
            }
            _ => Err(ProgramError::Solver(format!(
                "status {status_name} after {iterations} iterations"
            ))),
        };
        self.last = Some((assembled, result.as_ref().ok().cloned()));
        result
    }
}

/// A sparse matrix in the export's form (CSC, 0-based).
#[derive(Debug, Clone, Serialize)]
pub struct CscExport {
    pub m: usize,
    pub n: usize,
    pub colptr: Vec<usize>,
    pub rowval: Vec<usize>,
    pub nzval: Vec<f64>,
}

impl From<&CscMatrix<f64>> for CscExport {
    fn from(m: &CscMatrix<f64>) -> Self {
        Self {
            m: m.m,
            n: m.n,
            colptr: m.colptr.clone(),
            rowval: m.rowval.clone(),
            nzval: m.nzval.clone(),
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct ConeExport {
    #[serde(rename = "type")]
    pub kind: &'static str,
    pub dim: usize,
}

/// The program as solved, in Clarabel's convention, for other solvers to check (`--export-qp`).
#[derive(Debug, Clone, Serialize)]
#[allow(non_snake_case)]
pub struct QpExport {
    /// Upper triangle.
    pub P: CscExport,
    pub q: Vec<f64>,
    pub A: CscExport,
    pub b: Vec<f64>,
    pub cones: Vec<ConeExport>,
    pub x: Option<Vec<f64>>,
    /// `1/2 x'Px + q'x` at `x` (without the constant of eq. 22).
    pub objective: Option<f64>,
    pub status: String,
    pub solve_time_s: Option<f64>,
}

impl QpExport {
    pub fn new(assembled: &Assembled, solution: Option<&Solution>, status: &str) -> Self {
        let cones = assembled
            .cones
            .iter()
            .map(|c| match c {
                SupportedConeT::ZeroConeT(d) => ConeExport {
                    kind: "zero",
                    dim: *d,
                },
                SupportedConeT::NonnegativeConeT(d) => ConeExport {
                    kind: "nonneg",
                    dim: *d,
                },
                SupportedConeT::SecondOrderConeT(d) => ConeExport {
                    kind: "soc",
                    dim: *d,
                },
                _ => unreachable!("the step program uses zero, nonnegative and SOC cones only"),
            })
            .collect();
        Self {
            P: (&assembled.p).into(),
            q: assembled.q.clone(),
            A: (&assembled.a).into(),
            b: assembled.b.clone(),
            cones,
            x: solution.map(|s| s.x.clone()),
            objective: solution.map(|s| s.objective - assembled.objective_constant),
            status: status.to_string(),
            solve_time_s: solution.map(|s| s.solve_time_s),
        }
    }
}
