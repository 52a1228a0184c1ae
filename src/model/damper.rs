//! MR damper models: the paper's eq. (1) with its inverse eq. (13), and the
//! Bingham and hysteretic bi-viscous models the paper compares against.
//!
//! All forces are in newtons, positive when the damper resists extension
//! (it enters the sprung-mass equation as `ms·z̈s = −ks·zdef − F`).

use crate::model::vehicle::MrDamperParams;

/// What drives the damper during one control period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DamperInput {
    /// Semi-active: the MR damper of eq. (1) at this coil current, A.
    Current(f64),
    /// Active: the controllable part is this force, N, applied directly on top
    /// of the linear `a3·v` part (the paper's active suspension).
    Force(f64),
}

/// The paper's MR damper model, eq. (1):
///
/// `F = (a0 + a1·i)·tanh(a2·v) + a3·v`, `v = żdef + (V0/X0)·zdef`.
///
/// `v` is the *hysteretic velocity*: the deflection term shifts the zero of
/// the force away from zero velocity and so draws the hysteresis loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MrDamper {
    /// Table 2 parameters and the coil current range [`Self::current_for_force`] saturates to.
    pub params: MrDamperParams,
}

impl MrDamper {
    /// The total damper force Fmd, N, for what drives it: eq. (1) at a coil
    /// current, or an active force on top of the linear `a3·v` part. The one
    /// place both plants (quarter car and full car) take it from.
    #[inline]
    pub fn force_for(
        &self,
        deflection_m: f64,
        deflection_rate_mps: f64,
        input: DamperInput,
    ) -> f64 {
        match input {
            DamperInput::Current(current_a) => {
                self.force(deflection_m, deflection_rate_mps, current_a)
            }
            DamperInput::Force(force_n) => {
                force_n
                    + self
                        .viscous_force(self.hysteretic_velocity(deflection_m, deflection_rate_mps))
            }
        }
    }

    /// A damper with these parameters (not validated here: see
    /// [`crate::model::vehicle::Vehicle::validate`]).
    pub fn new(params: MrDamperParams) -> Self {
        MrDamper { params }
    }

    /// `v = żdef + (V0/X0)·zdef`, m/s.
    #[inline]
    pub(crate) fn hysteretic_velocity(&self, deflection_m: f64, deflection_rate_mps: f64) -> f64 {
        deflection_rate_mps + self.params.v0_over_x0_per_s * deflection_m
    }

    /// Total damper force of eq. (1), N. The current is used as given: the
    /// caller saturates it (a real coil cannot exceed its driver's range).
    #[inline]
    pub fn force(&self, deflection_m: f64, deflection_rate_mps: f64, current_a: f64) -> f64 {
        let v = self.hysteretic_velocity(deflection_m, deflection_rate_mps);
        self.controllable_force(v, current_a) + self.viscous_force(v)
    }

    /// The nonlinear, current-controlled part `u = (a0 + a1·i)·tanh(a2·v)`:
    /// the control input of the state-space model (7).
    #[inline]
    pub fn controllable_force(&self, hysteretic_velocity_mps: f64, current_a: f64) -> f64 {
        let p = &self.params;
        (p.a0_n + p.a1_n_per_a * current_a) * (p.a2_s_per_m * hysteretic_velocity_mps).tanh()
    }

    /// The linear part `a3·v` (inside the A matrix of model (7)).
    #[inline]
    pub fn viscous_force(&self, hysteretic_velocity_mps: f64) -> f64 {
        self.params.a3_ns_per_m * hysteretic_velocity_mps
    }

    /// Inverse model, eq. (13): the coil current that makes the controllable
    /// part equal `desired_force_n`, saturated to `[min_current_a, max_current_a]`.
    ///
    /// A semi-active damper can only push against `v`: where `tanh(a2·v)` is
    /// zero or has the other sign than the desired force, no current gives
    /// that force and the least-resisting bound (`min_current_a`) is returned.
    /// Never divides by zero and never returns NaN, whatever the inputs.
    #[inline]
    pub(crate) fn current_for_force(
        &self,
        desired_force_n: f64,
        deflection_m: f64,
        deflection_rate_mps: f64,
    ) -> f64 {
        let p = &self.params;
        let direction =
            (p.a2_s_per_m * self.hysteretic_velocity(deflection_m, deflection_rate_mps)).tanh();
        // `!(x > 0)` also catches NaN in either factor.
        if !(desired_force_n * direction > 0.0) {
            return p.min_current_a;
        }
        let current = (desired_force_n / direction - p.a0_n) / p.a1_n_per_a;
        if current.is_nan() {
            return p.min_current_a;
        }
        current.clamp(p.min_current_a, p.max_current_a)
    }
}

/// Bingham model (Stanway et al. 1987): `F = c1·sgn(żdef) + c2·żdef`, with the
/// friction force made current-dependent, `c1 = f0 + f1·i`, so that it can be
/// fitted and compared across currents like eq. (1). It has no stiffness and
/// no hysteresis: the special case of eq. (1) with V0/X0 = 0 and a2 → ∞.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bingham {
    /// f0: friction (yield) force at zero current, N.
    pub friction_n: f64,
    /// f1: friction force gained per ampere, N/A.
    pub friction_per_a: f64,
    /// c2: viscous damping, N·s/m.
    pub viscous_ns_per_m: f64,
}

impl Bingham {
    /// Damper force, N, at deflection rate `żdef` (m/s) and coil current (A).
    /// The friction term is zero at exactly zero rate (sgn 0 = 0).
    pub fn force(&self, deflection_rate_mps: f64, current_a: f64) -> f64 {
        let c1 = self.friction_n + self.friction_per_a * current_a;
        let sign = if deflection_rate_mps > 0.0 {
            1.0
        } else if deflection_rate_mps < 0.0 {
            -1.0
        } else {
            0.0
        };
        c1 * sign + self.viscous_ns_per_m * deflection_rate_mps
    }
}

/// Hysteretic bi-viscous model: N. M. Wereley, L. Pang, G. M. Kamath,
/// "Idealized hysteresis modeling of electrorheological and magnetorheological
/// dampers", J. Intell. Mater. Syst. Struct. 9(8):642–649, 1998 (the paper's
/// ref. \[20\]).
///
/// Four parameters: pre-yield damping `Cpr`, post-yield damping `Cpo`, yield
/// force `Fy` (here `fy0 + fy1·i`) and the zero-force velocity intercept `v0`.
/// Six linear sections, chosen by the sign of the piston acceleration:
///
/// ```text
/// accelerating (ẍ ≥ 0):  ẋ ≤ −v1: Cpo·ẋ − Fy   −v1 ≤ ẋ ≤ v2: Cpr·(ẋ − v0)   ẋ ≥ v2: Cpo·ẋ + Fy
/// decelerating (ẍ < 0):  ẋ ≥  v1: Cpo·ẋ + Fy   −v2 ≤ ẋ ≤ v1: Cpr·(ẋ + v0)   ẋ ≤ −v2: Cpo·ẋ − Fy
/// v1 = (Fy − Cpr·v0)/(Cpr − Cpo),  v2 = (Fy + Cpr·v0)/(Cpr − Cpo)
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BiViscous {
    /// Cpr: pre-yield damping (the steep branch through ±v0), N·s/m.
    pub pre_yield_damping_ns_per_m: f64,
    /// Cpo: post-yield damping, N·s/m.
    pub post_yield_damping_ns_per_m: f64,
    /// Fy0: yield force at zero current, N.
    pub yield_force_n: f64,
    /// Fy1: yield force gained per ampere, N/A.
    pub yield_force_per_a: f64,
    /// v0: velocity intercept of the pre-yield branch (zero force at +v0 when
    /// accelerating, at −v0 when decelerating), m/s.
    pub zero_force_velocity_mps: f64,
}

impl BiViscous {
    /// Damper force, N, at piston velocity ẋ (m/s) and coil current (A);
    /// `accelerating` (ẍ ≥ 0) picks the branch of the loop. `Cpr − Cpo` is
    /// floored at machine epsilon so that the breakpoints stay finite.
    pub fn force(&self, velocity_mps: f64, accelerating: bool, current_a: f64) -> f64 {
        let cpr = self.pre_yield_damping_ns_per_m;
        let cpo = self.post_yield_damping_ns_per_m;
        let fy = self.yield_force_n + self.yield_force_per_a * current_a;
        let v0 = self.zero_force_velocity_mps;
        let span = (cpr - cpo).max(f64::EPSILON);
        let v1 = (fy - cpr * v0) / span;
        let v2 = (fy + cpr * v0) / span;
        if accelerating {
            if velocity_mps <= -v1 {
                cpo * velocity_mps - fy
            } else if velocity_mps <= v2 {
                cpr * (velocity_mps - v0)
            } else {
                cpo * velocity_mps + fy
            }
        } else if velocity_mps >= v1 {
            cpo * velocity_mps + fy
        } else if velocity_mps >= -v2 {
            cpr * (velocity_mps + v0)
        } else {
            cpo * velocity_mps - fy
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::vehicle::Vehicle;

    fn paper() -> MrDamper {
        MrDamper::new(Vehicle::paper().damper)
    }

    #[test]
    fn force_matches_eq1_by_hand() {
        let d = paper();
        // zdef = 0.01 m, żdef = 0.2 m/s, i = 1 A: v = 0.2 + 6.05·0.01 = 0.2605
        let v: f64 = 0.2605;
        let expected = (236.3 + 655.8) * (4.67 * v).tanh() + 343.1 * v;
        assert!((d.force(0.01, 0.2, 1.0) - expected).abs() < 1e-9);
    }

    #[test]
    fn semi_active_damper_never_creates_energy() {
        // The force always has the sign of v (the sign rule of eq. 1), so the
        // power F·v drawn through the hysteretic velocity is never negative, for
        // every current in range.
        let d = paper();
        for i in 0..=18 {
            let current = i as f64 * 0.1;
            for k in -200..=200 {
                let rate = k as f64 * 0.01;
                for defl in [-0.04, -0.01, 0.0, 0.02, 0.05] {
                    let v = d.hysteretic_velocity(defl, rate);
                    let f = d.force(defl, rate, current);
                    assert!(f * v >= 0.0, "F={f} v={v}");
                    let u = d.controllable_force(v, current);
                    assert!(u * v >= 0.0);
                }
            }
        }
    }

    #[test]
    fn inverse_round_trips_with_eq1_inside_limits() {
        let d = paper();
        for i in 0..=36 {
            let current = i as f64 * 0.05;
            for (defl, rate) in [
                (0.01, 0.3),
                (-0.02, -0.5),
                (0.0, 0.05),
                (0.03, -0.01),
                (-0.001, 1.2),
            ] {
                let v = d.hysteretic_velocity(defl, rate);
                let u = d.controllable_force(v, current);
                let back = d.current_for_force(u, defl, rate);
                assert!(
                    (back - current).abs() < 1e-9,
                    "i={current} back={back} v={v}"
                );
            }
        }
    }

    #[test]
    fn inverse_saturates_and_never_divides_by_zero() {
        let d = paper();
        // v = 0 exactly: tanh = 0.
        assert_eq!(d.current_for_force(500.0, 0.0, 0.0), 0.0);
        // Wrong sign: the damper cannot pull when v > 0.
        assert_eq!(d.current_for_force(-500.0, 0.0, 0.5), 0.0);
        // More than the damper can give: the upper bound.
        assert_eq!(d.current_for_force(1e6, 0.0, 0.5), 1.8);
        // Tiny v with large demand: still the bound, not infinity.
        assert_eq!(d.current_for_force(1000.0, 0.0, 1e-300), 1.8);
        // NaN and infinite inputs give a bound, never NaN.
        for (f, z, r) in [
            (f64::NAN, 0.0, 0.1),
            (1.0, f64::NAN, 0.1),
            (f64::INFINITY, 0.0, 0.1),
            (1.0, 0.0, f64::INFINITY),
        ] {
            let i = d.current_for_force(f, z, r);
            assert!((0.0..=1.8).contains(&i), "{f} {z} {r} -> {i}");
        }
    }

    #[test]
    fn bingham_is_the_limit_of_eq1() {
        let b = Bingham {
            friction_n: 236.3,
            friction_per_a: 655.8,
            viscous_ns_per_m: 343.1,
        };
        let mut p = Vehicle::paper().damper;
        p.v0_over_x0_per_s = 0.0;
        p.a2_s_per_m = 1e6;
        let d = MrDamper::new(p);
        for rate in [-1.0, -0.1, 0.05, 0.7] {
            assert!((b.force(rate, 1.0) - d.force(0.0, rate, 1.0)).abs() < 1e-6);
        }
    }

    #[test]
    fn biviscous_is_continuous_and_hysteretic() {
        let m = BiViscous {
            pre_yield_damping_ns_per_m: 20_000.0,
            post_yield_damping_ns_per_m: 600.0,
            yield_force_n: 400.0,
            yield_force_per_a: 500.0,
            zero_force_velocity_mps: 0.01,
        };
        for accelerating in [true, false] {
            let mut last = m.force(-1.0, accelerating, 1.0);
            for k in -999..=1000 {
                let f = m.force(k as f64 * 0.001, accelerating, 1.0);
                assert!((f - last).abs() < 25.0, "jump at {k}");
                last = f;
            }
        }
        // Zero force at +v0 when accelerating, −v0 when decelerating.
        assert!(m.force(0.01, true, 0.0).abs() < 1e-9);
        assert!(m.force(-0.01, false, 0.0).abs() < 1e-9);
    }
}
