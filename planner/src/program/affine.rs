//! Affine expressions of the program's variables, and the rows they become.
//!
//! Every expression keeps its terms in the order it was built, explicit zeros included, so that
//! the same kind of step always produces the same sparsity: the persistent solver can then take
//! new data in place.

use nalgebra::{Matrix3, Vector3};

/// `sum coeff_k x[var_k] + constant`.
#[derive(Debug, Clone, PartialEq)]
pub struct Affine {
    pub terms: Vec<(usize, f64)>,
    pub constant: f64,
}

impl Affine {
    pub fn constant(c: f64) -> Self {
        Self {
            terms: Vec::new(),
            constant: c,
        }
    }

    pub fn variable(var: usize) -> Self {
        Self {
            terms: vec![(var, 1.0)],
            constant: 0.0,
        }
    }

    /// `a self + b other`.
    pub fn combine(&self, a: f64, other: &Affine, b: f64) -> Affine {
        let mut terms: Vec<(usize, f64)> = self.terms.iter().map(|&(v, c)| (v, a * c)).collect();
        terms.extend(other.terms.iter().map(|&(v, c)| (v, b * c)));
        Affine {
            terms,
            constant: a * self.constant + b * other.constant,
        }
    }

    pub fn plus(&self, c: f64) -> Affine {
        Affine {
            terms: self.terms.clone(),
            constant: self.constant + c,
        }
    }

    pub fn scaled(&self, a: f64) -> Affine {
        self.combine(a, &Affine::constant(0.0), 0.0)
    }

    /// Value at `x`.
    pub fn eval(&self, x: &[f64]) -> f64 {
        self.constant + self.terms.iter().map(|&(v, c)| c * x[v]).sum::<f64>()
    }
}

/// A point of the program: three affine coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct AffinePoint(pub [Affine; 3]);

impl AffinePoint {
    pub fn constant(p: &Vector3<f64>) -> Self {
        Self([0, 1, 2].map(|k| Affine::constant(p[k])))
    }

    /// The variables `first .. first + 3`.
    pub fn variables(first: usize) -> Self {
        Self([0, 1, 2].map(|k| Affine::variable(first + k)))
    }

    pub fn sub(&self, other: &AffinePoint) -> AffinePoint {
        AffinePoint([0, 1, 2].map(|k| self.0[k].combine(1.0, &other.0[k], -1.0)))
    }

    pub fn add_constant(&self, v: &Vector3<f64>) -> AffinePoint {
        AffinePoint([0, 1, 2].map(|k| self.0[k].plus(v[k])))
    }

    /// `m self`, every coefficient of `m` kept (zeros too).
    pub fn transform(&self, m: &Matrix3<f64>) -> AffinePoint {
        AffinePoint([0, 1, 2].map(|r| {
            let mut out = Affine::constant(0.0);
            for c in 0..3 {
                out = out.combine(1.0, &self.0[c], m[(r, c)]);
            }
            out
        }))
    }

    /// `n . self`, every coefficient kept.
    pub fn dot(&self, n: &Vector3<f64>) -> Affine {
        let mut out = Affine::constant(0.0);
        for c in 0..3 {
            out = out.combine(1.0, &self.0[c], n[c]);
        }
        out
    }

    pub fn z(&self) -> &Affine {
        &self.0[2]
    }

    pub fn eval(&self, x: &[f64]) -> Vector3<f64> {
        Vector3::new(self.0[0].eval(x), self.0[1].eval(x), self.0[2].eval(x))
    }
}

/// The program's constraints, grouped by cone in Clarabel's order: `s = expression(x)` with
/// `s = 0` (zero cone), `s >= 0` (nonnegative cone), or `s` in a second-order cone.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Rows {
    pub zero: Vec<Affine>,
    pub nonneg: Vec<Affine>,
    pub second_order: Vec<Vec<Affine>>,
    /// What each nonnegative row is, for reports: `(family, index)` ranges, the innermost
    /// label of a row first.
    pub labels: Vec<(String, std::ops::Range<usize>)>,
    /// What each second-order cone is.
    pub cone_labels: Vec<String>,
}

impl Rows {
    /// Record that the nonnegative rows and the cones added by `f` belong to `family`; labels
    /// nest, e.g. a leg's rows inside its family's.
    pub fn labelled(&mut self, family: &str, f: impl FnOnce(&mut Rows)) {
        let start = self.nonneg.len();
        f(self);
        let end = self.nonneg.len();
        self.labels.push((family.to_string(), start..end));
        // Cones an inner label has named keep its name.
        while self.cone_labels.len() < self.second_order.len() {
            self.cone_labels.push(family.to_string());
        }
    }

    pub fn row_count(&self) -> usize {
        self.zero.len() + self.nonneg.len() + self.second_order.iter().map(Vec::len).sum::<usize>()
    }

    /// The family of nonnegative row `k`.
    pub fn label_of(&self, k: usize) -> &str {
        self.labels
            .iter()
            .find(|(_, r)| r.contains(&k))
            .map(|(name, _)| name.as_str())
            .unwrap_or("unlabelled")
    }
}
