//! Interval arithmetic with second-order Taylor jets, for the planner's bounds over stretches of
//! a trajectory (its validation): an [`Interval`] encloses every value a quantity takes over a
//! time interval, and a [`Jet`] encloses the quantity and its first and second time derivatives
//! over it. Every operation rounds outwards (one ulp on the correctly rounded operations, more
//! on the library's sine and cosine), so an enclosure holds the exact real value.
//!
//! Hand-written rather than a crate: `inari`, the maintained IEEE 1788 implementation, needs a
//! nightly toolchain and a fixed target CPU, and no crate combines intervals with derivatives.

use std::ops::{Add, Mul, Neg, Sub};

/// What the kinematics needs of a number, so that one formula serves plain `f64` (exactly as
/// written, operation for operation) and enclosures ([`Jet`]).
pub trait Scalar:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Neg<Output = Self>
{
    fn sqrt(self) -> Self;
    fn square(self) -> Self;
    fn recip(self) -> Self;
    /// `self * k` for a constant `k`.
    fn scale(self, k: f64) -> Self;
    /// `self + k` for a constant `k`.
    fn offset(self, k: f64) -> Self;
    fn sin_cos(self) -> (Self, Self);
    /// `a + k self` for constants: a straight move from `a` by `k` at weight `self`.
    #[inline(always)]
    fn affine(self, a: f64, k: f64) -> Self {
        self.scale(k).offset(a)
    }
}

impl Scalar for f64 {
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn square(self) -> Self {
        self * self
    }
    #[inline(always)]
    fn recip(self) -> Self {
        1.0 / self
    }
    #[inline(always)]
    fn scale(self, k: f64) -> Self {
        self * k
    }
    #[inline(always)]
    fn offset(self, k: f64) -> Self {
        self + k
    }
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        f64::sin_cos(self)
    }
}

impl Scalar for Jet {
    #[inline(always)]
    fn sqrt(self) -> Self {
        Jet::sqrt(self)
    }
    #[inline(always)]
    fn square(self) -> Self {
        Jet::square(self)
    }
    #[inline(always)]
    fn recip(self) -> Self {
        Jet::recip(self)
    }
    #[inline(always)]
    fn scale(self, k: f64) -> Self {
        Jet::scale(self, k)
    }
    #[inline(always)]
    fn offset(self, k: f64) -> Self {
        Jet::offset(self, k)
    }
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        Jet::sin_cos(self)
    }
}

/// A value and its rate in plain floating point (forward-mode differentiation), for where an
/// enclosure is not needed: the middle of a [`Jet::centred`] interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dual {
    pub value: f64,
    pub rate: f64,
}

impl Dual {
    /// Time itself at `t`.
    pub const fn time(t_s: f64) -> Self {
        Self {
            value: t_s,
            rate: 1.0,
        }
    }

    /// A point enclosure (value and rate widened by `slack`, no acceleration) for
    /// [`Jet::centred`].
    pub fn widened(self, slack: f64) -> Jet {
        let around = |v: f64| Interval::new(v - slack, v + slack);
        Jet {
            value: around(self.value),
            rate: around(self.rate),
            accel: Interval::new(f64::NAN, f64::NAN),
        }
    }
}

impl Add for Dual {
    type Output = Self;
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        Self {
            value: self.value + o.value,
            rate: self.rate + o.rate,
        }
    }
}

impl Sub for Dual {
    type Output = Self;
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        Self {
            value: self.value - o.value,
            rate: self.rate - o.rate,
        }
    }
}

impl Neg for Dual {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        Self {
            value: -self.value,
            rate: -self.rate,
        }
    }
}

impl Mul for Dual {
    type Output = Self;
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        Self {
            value: self.value * o.value,
            rate: self.rate * o.value + self.value * o.rate,
        }
    }
}

impl Scalar for Dual {
    #[inline(always)]
    fn sqrt(self) -> Self {
        let value = self.value.sqrt();
        Self {
            value,
            rate: self.rate / (2.0 * value),
        }
    }
    #[inline(always)]
    fn square(self) -> Self {
        self * self
    }
    #[inline(always)]
    fn recip(self) -> Self {
        let value = 1.0 / self.value;
        Self {
            value,
            rate: -self.rate * value * value,
        }
    }
    #[inline(always)]
    fn scale(self, k: f64) -> Self {
        Self {
            value: self.value * k,
            rate: self.rate * k,
        }
    }
    #[inline(always)]
    fn offset(self, k: f64) -> Self {
        Self {
            value: self.value + k,
            rate: self.rate,
        }
    }
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        let (s, c) = self.value.sin_cos();
        (
            Self {
                value: s,
                rate: c * self.rate,
            },
            Self {
                value: c,
                rate: -s * self.rate,
            },
        )
    }
}

/// A closed interval `[lo, hi]`. An unusable one (NaN at both ends: a square root of a negative
/// number, a reciprocal of an interval holding zero) stays NaN through every operation and so
/// fails every test it is put to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interval {
    pub lo: f64,
    pub hi: f64,
}

/// Outward rounding of a result computed to within half an ulp: one relative epsilon (at least
/// an ulp of any normal number) and a floor far below any length or rate here, branch-free
/// (`next_down`/`next_up` branch on the special values).
#[inline(always)]
fn down(v: f64) -> f64 {
    v - (v.abs() * f64::EPSILON + 1e-300)
}

#[inline(always)]
fn up(v: f64) -> f64 {
    v + (v.abs() * f64::EPSILON + 1e-300)
}

impl Interval {
    pub const ZERO: Self = Self::point(0.0);

    pub const fn new(lo: f64, hi: f64) -> Self {
        Self { lo, hi }
    }

    pub const fn point(v: f64) -> Self {
        Self { lo: v, hi: v }
    }

    /// The largest absolute value in the interval (NaN if either end is).
    #[inline]
    pub fn magnitude(self) -> f64 {
        let (a, b) = (self.lo.abs(), self.hi.abs());
        if a.is_nan() || b.is_nan() {
            f64::NAN
        } else {
            a.max(b)
        }
    }

    /// The common part of two enclosures of one quantity; NaN when either is unusable (or
    /// they do not meet, which sound enclosures always do).
    #[inline]
    pub fn intersect(self, other: Self) -> Self {
        let (lo, hi) = (self.lo.max(other.lo), self.hi.min(other.hi));
        if (self.lo + self.hi + other.lo + other.hi).is_nan() || lo > hi {
            return Self::new(f64::NAN, f64::NAN);
        }
        Self::new(lo, hi)
    }

    /// Whether `v` lies in the interval.
    pub fn contains(self, v: f64) -> bool {
        self.lo <= v && v <= self.hi
    }

    #[inline]
    pub fn mid(self) -> f64 {
        0.5 * (self.lo + self.hi)
    }

    /// `self * k` for an exact constant `k`.
    #[inline]
    pub fn scale(self, k: f64) -> Self {
        let (a, b) = (self.lo * k, self.hi * k);
        if k >= 0.0 {
            Self::new(down(a), up(b))
        } else {
            Self::new(down(b), up(a))
        }
    }

    /// `self + k` for an exact constant `k`.
    #[inline]
    pub fn offset(self, k: f64) -> Self {
        Self::new(down(self.lo + k), up(self.hi + k))
    }

    /// `self^2`, tighter than `self * self` (never negative).
    #[inline]
    pub fn square(self) -> Self {
        let (a, b) = (self.lo * self.lo, self.hi * self.hi);
        if self.lo >= 0.0 {
            Self::new(down(a), up(b))
        } else if self.hi <= 0.0 {
            Self::new(down(b), up(a))
        } else if self.lo <= self.hi {
            Self::new(0.0, up(a.max(b)))
        } else {
            Self::new(f64::NAN, f64::NAN)
        }
    }

    /// `sqrt` of the interval; NaN where it reaches below zero (the enclosure is then unusable).
    #[inline]
    pub fn sqrt(self) -> Self {
        if self.lo.is_nan() || self.lo < 0.0 {
            return Self::new(f64::NAN, f64::NAN);
        }
        Self::new(down(self.lo.sqrt()).max(0.0), up(self.hi.sqrt()))
    }

    /// `1 / self`; NaN where the interval holds zero.
    #[inline]
    pub fn recip(self) -> Self {
        if !(self.lo > 0.0 || self.hi < 0.0) {
            return Self::new(f64::NAN, f64::NAN);
        }
        Self::new(down(1.0 / self.hi), up(1.0 / self.lo))
    }

    /// Sine and cosine. Around the midpoint `m` with half-width `r`:
    /// `|sin x - sin m| <= |cos m| r + r^2 / 2` (Taylor with the remainder bounded by one), and
    /// likewise for the cosine; widened by the library's error (a few ulps of one) and clamped to
    /// [-1, 1].
    #[inline]
    pub fn sin_cos(self) -> (Self, Self) {
        let m = self.mid();
        if m.is_nan() {
            return (Self::new(f64::NAN, f64::NAN), Self::new(f64::NAN, f64::NAN));
        }
        let r = up((self.hi - m).max(m - self.lo));
        let (s, c) = m.sin_cos();
        let curvature = 0.5 * r * r;
        const LIBM: f64 = 4.0 * f64::EPSILON;
        let ds = up(up(c.abs() * r + curvature) + LIBM);
        let dc = up(up(s.abs() * r + curvature) + LIBM);
        let clamp = |v: f64, d: f64| Self::new(down(v - d).max(-1.0), up(v + d).min(1.0));
        (clamp(s, ds), clamp(c, dc))
    }
}

impl Add for Interval {
    type Output = Self;
    #[inline]
    fn add(self, o: Self) -> Self {
        Self::new(down(self.lo + o.lo), up(self.hi + o.hi))
    }
}

impl Sub for Interval {
    type Output = Self;
    #[inline]
    fn sub(self, o: Self) -> Self {
        Self::new(down(self.lo - o.hi), up(self.hi - o.lo))
    }
}

impl Neg for Interval {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        Self::new(-self.hi, -self.lo)
    }
}

impl Mul for Interval {
    type Output = Self;
    #[inline]
    fn mul(self, o: Self) -> Self {
        let p = [
            self.lo * o.lo,
            self.lo * o.hi,
            self.hi * o.lo,
            self.hi * o.hi,
        ];
        // `min`/`max` would drop a NaN: an unusable factor (NaN at both ends, as every
        // operation here makes it) or infinite one makes the product unusable too.
        if (self.lo + self.hi + o.lo + o.hi).is_nan() {
            return Self::new(f64::NAN, f64::NAN);
        }
        let lo = p[0].min(p[1]).min(p[2].min(p[3]));
        let hi = p[0].max(p[1]).max(p[2].max(p[3]));
        Self::new(down(lo), up(hi))
    }
}

/// A quantity over a time interval: enclosures of its value and of its first and second time
/// derivatives (each over the whole interval, independently).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jet {
    pub value: Interval,
    pub rate: Interval,
    pub accel: Interval,
}

impl Jet {
    /// Time itself over `[t0, t1]`.
    pub const fn time(t0_s: f64, t1_s: f64) -> Self {
        Self {
            value: Interval::new(t0_s, t1_s),
            rate: Interval::point(1.0),
            accel: Interval::ZERO,
        }
    }

    /// Tighter enclosures of a quantity over `[t0, t1]` by the mean value theorem, from `self`
    /// (its enclosures over the interval) and `at_mid` (its value and rate at `t_mid` within it;
    /// its acceleration is not used): the rate within
    /// `rate(t_mid) + accel [t0 - t_mid, t1 - t_mid]`, the value within `value(t_mid) + rate
    /// [...]`. Over short intervals these are much narrower than the direct enclosures, which
    /// count every appearance of a variable in a formula as independent.
    pub fn centred(self, at_mid: Jet, t0: f64, t_mid: f64, t1: f64) -> Self {
        let span = Interval::new(t0, t1) - Interval::point(t_mid);
        let rate = self.rate.intersect(at_mid.rate + self.accel * span);
        let value = self.value.intersect(at_mid.value + rate * span);
        Self {
            value,
            rate,
            accel: self.accel,
        }
    }

    /// `self * k` for an exact constant `k`.
    #[inline]
    pub fn scale(self, k: f64) -> Self {
        Self {
            value: self.value.scale(k),
            rate: self.rate.scale(k),
            accel: self.accel.scale(k),
        }
    }

    /// `self + k` for an exact constant `k`.
    #[inline]
    pub fn offset(self, k: f64) -> Self {
        Self {
            value: self.value.offset(k),
            ..self
        }
    }

    #[inline]
    pub fn square(self) -> Self {
        // (f^2)' = 2 f f', (f^2)'' = 2 (f'^2 + f f'').
        Self {
            value: self.value.square(),
            rate: (self.value * self.rate).scale(2.0),
            accel: (self.rate.square() + self.value * self.accel).scale(2.0),
        }
    }

    #[inline]
    pub fn sqrt(self) -> Self {
        // s = sqrt f: s' = f' / 2s, s'' = (f'' - 2 s'^2) / 2s.
        let value = self.value.sqrt();
        let half_inverse = value.recip().scale(0.5);
        let rate = self.rate * half_inverse;
        let accel = (self.accel - rate.square().scale(2.0)) * half_inverse;
        Self { value, rate, accel }
    }

    #[inline]
    pub fn recip(self) -> Self {
        // r = 1 / f: r' = -f' r^2, r'' = (2 f'^2 r - f'') r^2.
        let value = self.value.recip();
        let r2 = value.square();
        Self {
            value,
            rate: -(self.rate * r2),
            accel: ((self.rate.square() * value).scale(2.0) - self.accel) * r2,
        }
    }

    /// Sine and cosine.
    #[inline]
    pub fn sin_cos(self) -> (Self, Self) {
        // sin' = cos f', sin'' = -sin f'^2 + cos f''; cos' = -sin f', cos'' = -cos f'^2 - sin f''.
        let (s, c) = self.value.sin_cos();
        let r2 = self.rate.square();
        let sin = Self {
            value: s,
            rate: c * self.rate,
            accel: c * self.accel - s * r2,
        };
        let cos = Self {
            value: c,
            rate: -(s * self.rate),
            accel: -(c * r2 + s * self.accel),
        };
        (sin, cos)
    }
}

impl Add for Jet {
    type Output = Self;
    #[inline]
    fn add(self, o: Self) -> Self {
        Self {
            value: self.value + o.value,
            rate: self.rate + o.rate,
            accel: self.accel + o.accel,
        }
    }
}

impl Sub for Jet {
    type Output = Self;
    #[inline]
    fn sub(self, o: Self) -> Self {
        Self {
            value: self.value - o.value,
            rate: self.rate - o.rate,
            accel: self.accel - o.accel,
        }
    }
}

impl Neg for Jet {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        Self {
            value: -self.value,
            rate: -self.rate,
            accel: -self.accel,
        }
    }
}

impl Mul for Jet {
    type Output = Self;
    #[inline]
    fn mul(self, o: Self) -> Self {
        // (fg)' = f'g + fg', (fg)'' = f''g + 2f'g' + fg''.
        Self {
            value: self.value * o.value,
            rate: self.rate * o.value + self.value * o.rate,
            accel: self.accel * o.value + (self.rate * o.rate).scale(2.0) + self.value * o.accel,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn interval_operations_match_hand_worked_bounds() {
        let a = Interval::new(-1.0, 2.0);
        let b = Interval::new(3.0, 4.0);
        let p = a * b;
        assert!(p.lo <= -4.0 && p.lo > -4.0 - 1e-12 && p.hi >= 8.0 && p.hi < 8.0 + 1e-12);
        let s = a.square();
        assert!(s.lo == 0.0 && s.hi >= 4.0 && s.hi < 4.0 + 1e-12);
        let r = b.recip();
        assert!(r.lo <= 0.25 && r.hi >= 1.0 / 3.0 && r.hi < 1.0 / 3.0 + 1e-12);
        assert!(
            a.recip().lo.is_nan(),
            "an interval holding zero has no reciprocal"
        );
        assert!(
            a.sqrt().lo.is_nan(),
            "a negative interval has no square root"
        );
        assert_eq!(a.magnitude(), 2.0);
        assert!(
            a.intersect(b).lo.is_nan(),
            "disjoint enclosures of one quantity are unusable"
        );
        assert_eq!(
            a.intersect(Interval::new(0.5, 3.0)),
            Interval::new(0.5, 2.0)
        );
        let unusable = Interval::new(f64::NAN, f64::NAN);
        assert!(unusable.intersect(b).lo.is_nan() && (unusable * b).hi.is_nan());
        assert!(unusable.sin_cos().0.lo.is_nan() && unusable.square().hi.is_nan());
        // Outward rounding: 0.1 + 0.2 is not 0.3 in binary, and the sum holds the real one.
        let sum = Interval::point(0.1) + Interval::point(0.2);
        assert!(sum.lo < sum.hi && sum.contains(0.30000000000000004));
    }

    #[test]
    fn a_jet_of_t_squared_has_the_textbook_derivatives() {
        // t^2 over [1, 2]: value [1, 4], rate 2t in [2, 4], accel exactly 2.
        let j = Jet::time(1.0, 2.0).square();
        assert!(j.value.contains(1.0) && j.value.contains(4.0) && j.value.hi < 4.0 + 1e-12);
        assert!(j.rate.contains(2.0) && j.rate.contains(4.0) && j.rate.hi < 4.0 + 1e-12);
        assert!(j.accel.contains(2.0) && j.accel.hi - j.accel.lo < 1e-12);
    }

    /// A test function of t built from every operation, with its derivatives by hand.
    fn composite(t: Jet) -> Jet {
        let (s, c) = t.scale(1.3).offset(0.2).sin_cos();
        let radius = (s.square() + c.scale(0.5).offset(2.0).square()).sqrt();
        radius * (t.offset(1.5)).recip() - c
    }

    fn composite_dual(t: Dual) -> Dual {
        let (s, c) = t.scale(1.3).offset(0.2).sin_cos();
        let radius = (s.square() + c.scale(0.5).offset(2.0).square()).sqrt();
        radius * t.offset(1.5).recip() - c
    }

    fn composite_f64(t: f64) -> f64 {
        let u = 1.3 * t + 0.2;
        let (s, c) = u.sin_cos();
        (s * s + (0.5 * c + 2.0).powi(2)).sqrt() / (t + 1.5) - c
    }

    proptest! {
        /// Every value, and every finite-difference rate and acceleration (which the mean value
        /// theorem places among the derivatives), of points inside the interval lies in the
        /// enclosures.
        #[test]
        fn enclosures_hold_every_sample_and_finite_difference(
            t0 in -1.0f64..3.0,
            width in 1e-4f64..0.5,
            fractions in proptest::collection::vec(0.0f64..1.0, 8),
        ) {
            let t1 = t0 + width;
            let j = composite(Jet::time(t0, t1));
            let h = width / 64.0;
            for f in fractions {
                let t = t0 + h + f * (width - 2.0 * h);
                let (a, b, c) = (composite_f64(t - h), composite_f64(t), composite_f64(t + h));
                prop_assert!(j.value.contains(b), "value {b} outside {:?}", j.value);
                let rate = (c - a) / (2.0 * h);
                let slack = 1e-9;
                prop_assert!(j.rate.lo - slack <= rate && rate <= j.rate.hi + slack,
                    "rate {rate} outside {:?}", j.rate);
                let accel = (c - 2.0 * b + a) / (h * h);
                let slack = 1e-5 * (1.0 + accel.abs());
                prop_assert!(j.accel.lo - slack <= accel && accel <= j.accel.hi + slack,
                    "accel {accel} outside {:?}", j.accel);
            }
        }

        /// Narrow intervals give usable enclosures: the direct one within a small multiple of the
        /// interval, the centred one (about an instant's dual) close to the range the function
        /// really sweeps.
        #[test]
        fn enclosures_are_within_a_small_factor_of_the_true_range(t0 in -1.0f64..3.0) {
            let width = 1e-3;
            let t_mid = t0 + width / 2.0;
            let direct = composite(Jet::time(t0, t0 + width));
            let mid = composite_dual(Dual::time(t_mid)).widened(1e-12);
            let centred = direct.centred(mid, t0, t_mid, t0 + width);
            let sweep = (0..=64)
                .map(|k| composite_f64(t0 + width * k as f64 / 64.0))
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
            let swept = (sweep.1 - sweep.0).max(1e-9);
            let span = |i: Interval| i.hi - i.lo;
            // |f'| < 10 and |f''| < 60 on this domain: the direct enclosure counts the cancelling
            // parts of f' apart, the centred one is off the swept range by the curvature term.
            prop_assert!(span(direct.value) < 20.0 * width, "{:?} over {swept}", direct.value);
            prop_assert!(span(centred.value) <= span(direct.value));
            prop_assert!(
                span(centred.value) < 1.5 * swept + 60.0 * width * width,
                "{:?} over {swept}",
                centred.value
            );
        }
    }
}
