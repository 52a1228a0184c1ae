//! The vehicle: quarter-car parameters (paper, Table 1) and MR damper
//! parameters (Table 2), with their physical plausibility rules and a
//! fingerprint. Every tool reads the same parameters, so a vehicle or a damper
//! change is made once; reading them from a file is [`crate::files::vehicle`].

use serde::{Deserialize, Serialize};

use crate::model::full_car::{Axle, FullCarParams};
pub use crate::model::GRAVITY_MPS2;

/// Upper bounds of the vehicle file's numbers (see [`Vehicle::validate`]):
/// each one well above any road vehicle, so only a typo meets it.
/// Sprung mass of one corner, kg (a quarter of a 40 t truck is 10 t).
pub const MAX_SPRUNG_MASS_KG: f64 = 10_000.0;
/// Unsprung mass of one corner, kg (a truck's twin-tyre axle end is ~500 kg).
pub const MAX_UNSPRUNG_MASS_KG: f64 = 2_000.0;
/// Spring or tyre stiffness, N/m (truck tyres are ~1e6 N/m).
pub const MAX_STIFFNESS_N_PER_M: f64 = 1e8;
/// Viscous damping, N·s/m (car dampers are ~1e3-1e4 N·s/m).
pub const MAX_DAMPING_NS_PER_M: f64 = 1e6;
/// Suspension travel, m (road vehicles have well under 0.5 m).
pub const MAX_DEFLECTION_M: f64 = 1.0;
/// Yield force terms a0 and a1 of eq. (1), N or N/A (large MR dampers: ~2e5 N).
pub const MAX_DAMPER_FORCE_N: f64 = 1e6;
/// The tanh slope a2 of eq. (1), s/m (the paper's is 4.67).
pub const MAX_TANH_SLOPE_S_PER_M: f64 = 1e4;
/// V0/X0 of eq. (1), 1/s (the paper's is 6.05).
pub const MAX_V0_OVER_X0_PER_S: f64 = 1e4;
/// Coil current, A: the same bound as any setting of the daemon
/// ([`crate::files::config::MAX_CURRENT_A`]).
pub const MAX_COIL_CURRENT_A: f64 = 10.0;

/// Quarter-car parameters (Table 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuarterCarParams {
    /// ms: sprung (body) mass of the quarter car, kg.
    pub sprung_mass_kg: f64,
    /// mu: unsprung (wheel) mass, kg.
    pub unsprung_mass_kg: f64,
    /// ks: suspension spring stiffness, N/m.
    pub spring_stiffness_n_per_m: f64,
    /// kt: tyre stiffness, N/m.
    pub tyre_stiffness_n_per_m: f64,
    /// ct: tyre damping, N·s/m.
    pub tyre_damping_ns_per_m: f64,
    /// Mechanical suspension travel limit, |zs − zu| ≤ zmax.
    pub max_deflection_m: f64,
}

/// Parameters of the MR damper model of eq. (1) (Table 2) and its current range.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MrDamperParams {
    /// a0: yield force at zero current.
    pub a0_n: f64,
    /// a1: yield force gained per ampere.
    pub a1_n_per_a: f64,
    /// a2: slope of the tanh in the hysteretic velocity.
    pub a2_s_per_m: f64,
    /// a3: viscous damping (c_mr).
    pub a3_ns_per_m: f64,
    /// V0/X0: ratio of the hysteretic critical velocity and displacement.
    pub v0_over_x0_per_s: f64,
    /// Lowest coil current the driver can command (normally 0 A).
    #[serde(default)]
    pub min_current_a: f64,
    /// Highest coil current the damper accepts.
    pub max_current_a: f64,
}

/// A whole vehicle file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vehicle {
    /// The quarter car, `[quarter_car]` in the file.
    pub quarter_car: QuarterCarParams,
    /// The MR damper, `[damper]` in the file.
    pub damper: MrDamperParams,
    /// Optional `[full_car]` table for the 7-DOF plant ([`crate::model::full_car`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub full_car: Option<FullCarParams>,
}

impl Vehicle {
    /// The paper's vehicle: Table 1 and Table 2, current 0–1.8 A.
    pub fn paper() -> Self {
        Vehicle {
            quarter_car: QuarterCarParams {
                sprung_mass_kg: 243.2,
                unsprung_mass_kg: 28.5,
                spring_stiffness_n_per_m: 10_680.0,
                tyre_stiffness_n_per_m: 25_278.0,
                tyre_damping_ns_per_m: 3.65,
                max_deflection_m: 0.05,
            },
            damper: MrDamperParams {
                a0_n: 236.3,
                a1_n_per_a: 655.8,
                a2_s_per_m: 4.67,
                a3_ns_per_m: 343.1,
                v0_over_x0_per_s: 6.05,
                min_current_a: 0.0,
                max_current_a: 1.8,
            },
            full_car: None,
        }
    }

    /// Physical plausibility: `(section, key, reason)` of the first violation.
    ///
    /// Every number has a lower and an upper bound. The upper bounds are far
    /// above any road vehicle (a quarter of a loaded heavy truck, a stiff
    /// race-car spring, an MR damper of a building's seismic isolator) and
    /// exist so that a typo such as `1e300` is refused here, at load time,
    /// instead of overflowing a simulation or a synthesised gain later.
    pub fn validate(&self) -> Result<(), (&'static str, &'static str, String)> {
        let q = &self.quarter_car;
        let d = &self.damper;
        // (section, key, value, zero allowed, upper bound)
        let ranges = [
            (
                "quarter_car",
                "sprung_mass_kg",
                q.sprung_mass_kg,
                false,
                MAX_SPRUNG_MASS_KG,
            ),
            (
                "quarter_car",
                "unsprung_mass_kg",
                q.unsprung_mass_kg,
                false,
                MAX_UNSPRUNG_MASS_KG,
            ),
            (
                "quarter_car",
                "spring_stiffness_n_per_m",
                q.spring_stiffness_n_per_m,
                false,
                MAX_STIFFNESS_N_PER_M,
            ),
            (
                "quarter_car",
                "tyre_stiffness_n_per_m",
                q.tyre_stiffness_n_per_m,
                false,
                MAX_STIFFNESS_N_PER_M,
            ),
            (
                "quarter_car",
                "tyre_damping_ns_per_m",
                q.tyre_damping_ns_per_m,
                true,
                MAX_DAMPING_NS_PER_M,
            ),
            (
                "quarter_car",
                "max_deflection_m",
                q.max_deflection_m,
                false,
                MAX_DEFLECTION_M,
            ),
            ("damper", "a0_n", d.a0_n, true, MAX_DAMPER_FORCE_N),
            (
                "damper",
                "a1_n_per_a",
                d.a1_n_per_a,
                true,
                MAX_DAMPER_FORCE_N,
            ),
            (
                "damper",
                "a2_s_per_m",
                d.a2_s_per_m,
                false,
                MAX_TANH_SLOPE_S_PER_M,
            ),
            (
                "damper",
                "a3_ns_per_m",
                d.a3_ns_per_m,
                true,
                MAX_DAMPING_NS_PER_M,
            ),
            (
                "damper",
                "v0_over_x0_per_s",
                d.v0_over_x0_per_s,
                true,
                MAX_V0_OVER_X0_PER_S,
            ),
            (
                "damper",
                "min_current_a",
                d.min_current_a,
                true,
                MAX_COIL_CURRENT_A,
            ),
            (
                "damper",
                "max_current_a",
                d.max_current_a,
                false,
                MAX_COIL_CURRENT_A,
            ),
        ];
        for (section, key, value, zero, high) in ranges {
            let low_ok = if zero { value >= 0.0 } else { value > 0.0 };
            if !value.is_finite() || !low_ok || value > high {
                let open = if zero { "[" } else { "(" };
                return Err((
                    section,
                    key,
                    format!("must be a finite number in {open}0, {high:e}], got {value}"),
                ));
            }
        }
        if d.min_current_a >= d.max_current_a {
            return Err((
                "damper",
                "min_current_a",
                format!("must be below max_current_a ({})", d.max_current_a),
            ));
        }
        if let Some(full_car) = &self.full_car {
            full_car
                .validate()
                .map_err(|(key, reason)| ("full_car", key, reason))?;
        }
        Ok(())
    }

    /// Static tyre load (ms + mu)·g, the NDTL denominator.
    pub fn static_tyre_load_n(&self) -> f64 {
        (self.quarter_car.sprung_mass_kg + self.quarter_car.unsprung_mass_kg) * GRAVITY_MPS2
    }

    /// The vehicle a per-axle gain for `axle` is designed and checked on: the
    /// quarter car of one of its corners in the full car (the `[full_car]`
    /// table, or the default full car without one;
    /// [`FullCarParams::axle_quarter_car`]), with
    /// this vehicle's damper and travel limit, and no full-car table.
    pub fn axle_corner(&self, axle: Axle) -> Vehicle {
        let full_car = FullCarParams::from_vehicle(self);
        Vehicle {
            quarter_car: full_car.axle_quarter_car(axle, self.quarter_car.max_deflection_m),
            damper: self.damper,
            full_car: None,
        }
    }

    /// A stable fingerprint of the parameters, written into gain files so a
    /// gain can be traced to the vehicle it was made for.
    pub fn fingerprint(&self) -> String {
        use sha2::{Digest, Sha256};
        // Gains are designed for the quarter car and damper: the optional
        // full-car table does not enter the fingerprint.
        let quarter = Vehicle {
            full_car: None,
            ..*self
        };
        let canonical = toml::to_string(&quarter).expect("vehicle serialises");
        let digest = Sha256::digest(canonical.as_bytes());
        digest.iter().take(8).map(|b| format!("{b:02x}")).collect()
    }
}

/// One named parameter set of a `--vertices` file.
#[derive(Debug, Clone, PartialEq)]
pub struct Vertex {
    /// The vertex's name, as written in the file (`name = "..."`).
    pub name: String,
    /// The whole parameter set: the base vehicle with the vertex's overrides.
    pub vehicle: Vehicle,
}

/// What the full car's parameters give with a vehicle file around them: the
/// vehicle composes the full car, so these live here and the full-car
/// module needs nothing of the vehicle's.
impl FullCarParams {
    /// The vehicle file's `[full_car]` table, or the default set without one.
    pub fn from_vehicle(vehicle: &Vehicle) -> Self {
        vehicle.full_car.unwrap_or_default()
    }

    /// The quarter car of one corner of `axle`: its static share of the body
    /// as the sprung mass, its wheel, spring and tyre. The full car has no
    /// tyre damping, so the corner model has none either; the travel limit
    /// is the vehicle file's. This is the plant a per-axle gain is designed
    /// and checked on.
    pub fn axle_quarter_car(&self, axle: Axle, max_deflection_m: f64) -> QuarterCarParams {
        let corner = axle.left_corner();
        QuarterCarParams {
            sprung_mass_kg: self.static_sprung_load_n(corner) / GRAVITY_MPS2,
            unsprung_mass_kg: self.unsprung_mass_kg(corner),
            spring_stiffness_n_per_m: self.spring_n_per_m(corner),
            tyre_stiffness_n_per_m: self.tyre_stiffness_n_per_m(corner),
            tyre_damping_ns_per_m: 0.0,
            max_deflection_m,
        }
    }
}
