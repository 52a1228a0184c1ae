//! The linear state-space model of Section 2.2, eq. (7), and its Euler
//! discretisation, eqs. (9)–(11). Used by synthesis and closed-loop analysis.
//!
//! x = [zs − zu, zu − zr, żs, żu], y = [zs − zu, żs − żu], ω = żr,
//! z = [z̈s, zdef/zmax, NDTL].

use crate::model::gain::OutputFeedbackGain;
use crate::model::vehicle::{Vehicle, GRAVITY_MPS2};
use nalgebra::{Matrix1x2, Matrix2x4, Matrix3x1, Matrix3x4, Matrix4, Vector4};

/// The matrices of model (7): continuous from [`Self::continuous`], or
/// discrete after [`Self::euler`] (then `a`, `b`, `b_road` are Ad, Bd, Bωd).
/// ẋ (or x⁺) = A·x + B·u + Bω·ω, y = Cy·x, z = Cz·x + Dz·u.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateSpace {
    /// A (or Ad), 4×4; holds the damper's linear part, kmr = a3·V0/X0 and cmr = a3.
    pub a: Matrix4<f64>,
    /// B (or Bd): where the controllable force u (N) enters, [0, 0, −1/ms, 1/mu]ᵀ.
    pub b: Vector4<f64>,
    /// Bω (or Bωd): where the road velocity ω = żr (m/s) enters, [0, −1, 0, ct/mu]ᵀ.
    pub b_road: Vector4<f64>,
    /// Cy, 2×4: the LVDT measurement y = [zs − zu, żs − żu].
    pub c_y: Matrix2x4<f64>,
    /// Cz, 3×4: the performance outputs z = [z̈s, zdef/zmax, NDTL] from the state.
    pub c_z: Matrix3x4<f64>,
    /// Dz, 3×1: the direct effect of u on z, [−1/ms, 0, 0]ᵀ.
    pub d_z: Matrix3x1<f64>,
}

impl StateSpace {
    /// Continuous model (7) of a vehicle.
    pub fn continuous(vehicle: &Vehicle) -> Self {
        let q = &vehicle.quarter_car;
        let d = &vehicle.damper;
        let (ms, mu, ks, kt, ct) = (
            q.sprung_mass_kg,
            q.unsprung_mass_kg,
            q.spring_stiffness_n_per_m,
            q.tyre_stiffness_n_per_m,
            q.tyre_damping_ns_per_m,
        );
        let kmr = d.a3_ns_per_m * d.v0_over_x0_per_s;
        let cmr = d.a3_ns_per_m;
        #[rustfmt::skip]
        let a = Matrix4::new(
            0.0, 0.0, 1.0, -1.0,
            0.0, 0.0, 0.0, 1.0,
            -(ks + kmr) / ms, 0.0, -cmr / ms, cmr / ms,
            (ks + kmr) / mu, -kt / mu, cmr / mu, -(cmr + ct) / mu,
        );
        let b = Vector4::new(0.0, 0.0, -1.0 / ms, 1.0 / mu);
        let b_road = Vector4::new(0.0, -1.0, 0.0, ct / mu);
        #[rustfmt::skip]
        let c_y = Matrix2x4::new(
            1.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 1.0, -1.0,
        );
        let ndtl = kt / ((ms + mu) * GRAVITY_MPS2);
        #[rustfmt::skip]
        let c_z = Matrix3x4::new(
            -(ks + kmr) / ms, 0.0, -cmr / ms, cmr / ms,
            1.0 / q.max_deflection_m, 0.0, 0.0, 0.0,
            0.0, ndtl, 0.0, 0.0,
        );
        let d_z = Matrix3x1::new(-1.0 / ms, 0.0, 0.0);
        StateSpace {
            a,
            b,
            b_road,
            c_y,
            c_z,
            d_z,
        }
    }

    /// Euler discretisation (9)–(11): Ad = I + Td·A, Bd = Td·B, Bωd = Td·Bω.
    pub fn euler(&self, td_s: f64) -> Self {
        StateSpace {
            a: Matrix4::identity() + self.a * td_s,
            b: self.b * td_s,
            b_road: self.b_road * td_s,
            ..*self
        }
    }

    /// Closed loop with `u = K·y`: (A + B·K·Cy, Bω, Cz + Dz·K·Cy).
    pub fn closed_loop(&self, gain: &OutputFeedbackGain) -> ClosedLoop {
        let k = Matrix1x2::new(gain.deflection_n_per_m, gain.deflection_rate_ns_per_m);
        ClosedLoop {
            a: self.a + self.b * k * self.c_y,
            b: self.b_road,
            c: self.c_z + self.d_z * k * self.c_y,
        }
    }

    /// The passive suspension as a linear model (u = 0: only the a3·v part).
    pub fn open_loop(&self) -> ClosedLoop {
        ClosedLoop {
            a: self.a,
            b: self.b_road,
            c: self.c_z,
        }
    }
}

/// A single-input, three-output linear system x⁺ = A·x + B·ω, z = C·x.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosedLoop {
    /// State matrix (A + B·K·Cy for a closed loop).
    pub a: Matrix4<f64>,
    /// Input vector of the road velocity ω (Bω).
    pub b: Vector4<f64>,
    /// Output matrix to z (Cz + Dz·K·Cy for a closed loop).
    pub c: Matrix3x4<f64>,
}
