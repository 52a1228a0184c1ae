//! Parameters of the seven-degree-of-freedom full vehicle (body heave, pitch,
//! roll and four wheels): the `[full_car]` table of the vehicle file, with
//! its validation and the static geometry and loads derived from it. The
//! dynamics are [`crate::sim::full_car`]; the values and their source are
//! documented on [`FullCarParams::jazar`].

use crate::model::GRAVITY_MPS2;
use serde::{Deserialize, Serialize};

/// The four corners, in the order of every per-corner array of this module.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Corner {
    /// Front left (index 0).
    FrontLeft = 0,
    /// Front right (index 1).
    FrontRight = 1,
    /// Rear left (index 2).
    RearLeft = 2,
    /// Rear right (index 3).
    RearRight = 3,
}

impl Corner {
    /// The four corners in array order: FL, FR, RL, RR.
    pub const ALL: [Corner; 4] = [
        Corner::FrontLeft,
        Corner::FrontRight,
        Corner::RearLeft,
        Corner::RearRight,
    ];

    /// On the front axle.
    pub fn is_front(self) -> bool {
        matches!(self, Corner::FrontLeft | Corner::FrontRight)
    }

    /// On the left side.
    pub fn is_left(self) -> bool {
        matches!(self, Corner::FrontLeft | Corner::RearLeft)
    }

    /// Short label: `"FL"`, `"FR"`, `"RL"` or `"RR"`.
    pub fn name(self) -> &'static str {
        ["FL", "FR", "RL", "RR"][self as usize]
    }

    /// The axle the corner is on.
    pub fn axle(self) -> Axle {
        if self.is_front() {
            Axle::Front
        } else {
            Axle::Rear
        }
    }
}

/// The two axles: a per-axle gain is the same on both corners of an axle,
/// because the car is symmetric left to right.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axle {
    /// FL and FR.
    Front,
    /// RL and RR.
    Rear,
}

impl Axle {
    /// Both axles, front first.
    pub const BOTH: [Axle; 2] = [Axle::Front, Axle::Rear];

    /// `"front"` or `"rear"`, as in gain files.
    pub fn name(self) -> &'static str {
        match self {
            Axle::Front => "front",
            Axle::Rear => "rear",
        }
    }

    /// The axle's left corner (its parameters are the axle's).
    pub fn left_corner(self) -> Corner {
        match self {
            Axle::Front => Corner::FrontLeft,
            Axle::Rear => Corner::RearLeft,
        }
    }
}

/// Full-car parameters: the `[full_car]` table of the vehicle file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FullCarParams {
    /// Sprung (body) mass, kg.
    pub sprung_mass_kg: f64,
    /// About the lateral axis through the CG.
    pub pitch_inertia_kg_m2: f64,
    /// About the longitudinal axis through the CG.
    pub roll_inertia_kg_m2: f64,
    /// a: CG to front axle.
    pub cg_to_front_axle_m: f64,
    /// b: CG to rear axle.
    pub cg_to_rear_axle_m: f64,
    /// Front track width, m.
    pub front_track_m: f64,
    /// Rear track width, m.
    pub rear_track_m: f64,
    /// Per corner (wheel rate), front axle.
    pub front_spring_n_per_m: f64,
    /// Per corner (wheel rate), rear axle.
    pub rear_spring_n_per_m: f64,
    /// Tyre vertical stiffness per front wheel, N/m.
    pub front_tyre_stiffness_n_per_m: f64,
    /// Tyre vertical stiffness per rear wheel, N/m.
    pub rear_tyre_stiffness_n_per_m: f64,
    /// Per corner.
    pub front_unsprung_mass_kg: f64,
    /// Per corner, rear axle.
    pub rear_unsprung_mass_kg: f64,
    /// MR damper coil resistance, for the coil power i²·R.
    pub coil_resistance_ohm: f64,
}

impl Default for FullCarParams {
    fn default() -> Self {
        Self::jazar()
    }
}

impl FullCarParams {
    /// Jazar (2014) full-car example, centre of gravity on the centre-line;
    /// coil resistance of the LORD RD-8040-1 (see the module documentation).
    pub fn jazar() -> Self {
        FullCarParams {
            sprung_mass_kg: 840.0,
            pitch_inertia_kg_m2: 1100.0,
            roll_inertia_kg_m2: 820.0,
            cg_to_front_axle_m: 1.4,
            cg_to_rear_axle_m: 1.47,
            front_track_m: 1.45,
            rear_track_m: 1.45,
            front_spring_n_per_m: 10_000.0,
            rear_spring_n_per_m: 13_000.0,
            front_tyre_stiffness_n_per_m: 200_000.0,
            rear_tyre_stiffness_n_per_m: 200_000.0,
            front_unsprung_mass_kg: 53.0,
            rear_unsprung_mass_kg: 76.0,
            coil_resistance_ohm: 5.0,
        }
    }

    /// Wheelbase `a + b`, m.
    pub fn wheelbase_m(&self) -> f64 {
        self.cg_to_front_axle_m + self.cg_to_rear_axle_m
    }

    /// Every value finite, > 0 and at most 1e8: `(key, reason)` of the first
    /// that is not.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let values = [
            ("sprung_mass_kg", self.sprung_mass_kg),
            ("pitch_inertia_kg_m2", self.pitch_inertia_kg_m2),
            ("roll_inertia_kg_m2", self.roll_inertia_kg_m2),
            ("cg_to_front_axle_m", self.cg_to_front_axle_m),
            ("cg_to_rear_axle_m", self.cg_to_rear_axle_m),
            ("front_track_m", self.front_track_m),
            ("rear_track_m", self.rear_track_m),
            ("front_spring_n_per_m", self.front_spring_n_per_m),
            ("rear_spring_n_per_m", self.rear_spring_n_per_m),
            (
                "front_tyre_stiffness_n_per_m",
                self.front_tyre_stiffness_n_per_m,
            ),
            (
                "rear_tyre_stiffness_n_per_m",
                self.rear_tyre_stiffness_n_per_m,
            ),
            ("front_unsprung_mass_kg", self.front_unsprung_mass_kg),
            ("rear_unsprung_mass_kg", self.rear_unsprung_mass_kg),
            ("coil_resistance_ohm", self.coil_resistance_ohm),
        ];
        // One generous upper bound for all of them (masses in kg, inertias in
        // kg·m², lengths in m, stiffnesses in N/m, a resistance in ohm): far
        // above any road vehicle, so only a typo such as 1e300 meets it.
        const MAX_VALUE: f64 = 1e8;
        for (key, value) in values {
            if !value.is_finite() || value <= 0.0 || value > MAX_VALUE {
                return Err((
                    key,
                    format!("must be a finite number in (0, {MAX_VALUE:e}], got {value}"),
                ));
            }
        }
        Ok(())
    }

    /// Static sprung load carried by one corner's spring, N: the front/rear
    /// split of `ms·g` is `b/(a+b)` and `a/(a+b)`, halved between the sides.
    pub fn static_sprung_load_n(&self, corner: Corner) -> f64 {
        let share = if corner.is_front() {
            self.cg_to_rear_axle_m
        } else {
            self.cg_to_front_axle_m
        };
        0.5 * self.sprung_mass_kg * GRAVITY_MPS2 * share / self.wheelbase_m()
    }

    /// Static tyre load of one corner, N: its sprung load plus its wheel's weight.
    pub fn static_tyre_load_n(&self, corner: Corner) -> f64 {
        self.static_sprung_load_n(corner) + self.unsprung_mass_kg(corner) * GRAVITY_MPS2
    }

    /// Unsprung mass of one corner, kg (its axle's value).
    pub fn unsprung_mass_kg(&self, corner: Corner) -> f64 {
        if corner.is_front() {
            self.front_unsprung_mass_kg
        } else {
            self.rear_unsprung_mass_kg
        }
    }

    /// Spring (wheel rate) of one corner, N/m (its axle's value).
    pub fn spring_n_per_m(&self, corner: Corner) -> f64 {
        if corner.is_front() {
            self.front_spring_n_per_m
        } else {
            self.rear_spring_n_per_m
        }
    }

    /// Tyre stiffness of one corner, N/m (its axle's value).
    pub fn tyre_stiffness_n_per_m(&self, corner: Corner) -> f64 {
        if corner.is_front() {
            self.front_tyre_stiffness_n_per_m
        } else {
            self.rear_tyre_stiffness_n_per_m
        }
    }

    /// `(x_c, y_c)`: `z_c = z + x_c·θ + y_c·φ` (see the module documentation).
    pub fn lever_arms_m(&self, corner: Corner) -> (f64, f64) {
        let x = if corner.is_front() {
            -self.cg_to_front_axle_m
        } else {
            self.cg_to_rear_axle_m
        };
        let half_track = 0.5
            * if corner.is_front() {
                self.front_track_m
            } else {
                self.rear_track_m
            };
        (
            x,
            if corner.is_left() {
                half_track
            } else {
                -half_track
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::vehicle::Vehicle;

    #[test]
    fn an_axle_corner_is_its_share_of_the_body_on_its_own_wheel_spring_and_tyre() {
        let p = FullCarParams::jazar();
        let front = p.axle_quarter_car(Axle::Front, 0.05);
        let rear = p.axle_quarter_car(Axle::Rear, 0.05);
        // 840 kg split b/(a+b) and a/(a+b), halved: 215.1 and 204.9 kg.
        assert!((front.sprung_mass_kg - 840.0 * 1.47 / 2.87 / 2.0).abs() < 1e-9);
        assert!((rear.sprung_mass_kg - 840.0 * 1.4 / 2.87 / 2.0).abs() < 1e-9);
        assert!((front.sprung_mass_kg + rear.sprung_mass_kg - 420.0).abs() < 1e-9);
        assert_eq!(
            (
                front.unsprung_mass_kg,
                front.spring_stiffness_n_per_m,
                front.tyre_stiffness_n_per_m
            ),
            (53.0, 10_000.0, 200_000.0)
        );
        assert_eq!(
            (
                rear.unsprung_mass_kg,
                rear.spring_stiffness_n_per_m,
                rear.tyre_stiffness_n_per_m
            ),
            (76.0, 13_000.0, 200_000.0)
        );
        let v = Vehicle::paper().axle_corner(Axle::Rear);
        assert_eq!(v.quarter_car, rear);
        assert!(v.validate().is_ok());
        assert_ne!(
            v.fingerprint(),
            Vehicle::paper().axle_corner(Axle::Front).fingerprint()
        );
        assert_eq!(Corner::RearRight.axle(), Axle::Rear);
    }
}
