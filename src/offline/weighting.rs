//! The weighted plant of the comfort-aware synthesis: the quarter car of
//! eq. (7) with the ISO 2631-1 Wk filter on its body acceleration as extra
//! states, and a performance vector that weighs what a person feels against
//! the suspension's travel and the tyre's grip:
//!
//! ```text
//! z = [ w_c · Wk(z̈s),  w_s · zdef/zmax,  w_t · NDTL,  w_f · u/((ms+mu)·g) ]
//! ```
//!
//! The last entry weighs the force the gain asks of the damper beyond its
//! linear a3·v part: u = 0 requests no current, and the semi-active damper
//! then rides as the passive one at 0 A. A larger w_f keeps K closer to
//! that.
//!
//! The Wk filter is [`crate::sim::metrics::wk_sections`] without its
//! 100 Hz band-limiting low-pass: three second-order sections, six states.
//! Dropping that section changes |Wk| by less than 0.1 % up to 20 Hz and by
//! 3 % at 50 Hz ([`wk_approximation_error`]), far above the 0.5–20 Hz where
//! the car moves; it keeps the Euler model stable at long Td (the 100 Hz
//! poles leave the unit circle above Td ≈ 2.25 ms). The filter output
//! has no direct term (the transition section is strictly proper), so only
//! the force entry of z has a Dz.
//!
//! Each section `(b2·s² + b1·s + b0)/(s² + (ω/Q)·s + ω²)` is realised with
//! two states of the same order of magnitude as its input,
//! `ξ1' = ω·ξ2`, `ξ2' = −ω·ξ1 − (ω/Q)·ξ2 + ω·v`, out `c1·ξ1 + c2·ξ2 + b2·v`
//! with `c1 = (b0 − b2·ω²)/ω²`, `c2 = (b1 − b2·ω/Q)/ω`: the transfer from
//! v to ξ1 is ω²/(s² + (ω/Q)s + ω²) (unit DC gain) and to ξ2 is
//! ω·s/(…), so Q of Theorem 1 is not asked to span the magnitudes of a
//! companion form.
//!
//! The measurements stay the LVDT's y = [zdef, żdef]: Cy of the weighted
//! plant is [Cy, 0], and K = F·G⁻¹ acts on y alone.

use crate::model::state_space::StateSpace;
use crate::model::vehicle::Vehicle;
use crate::offline::lmi::Plant;
use crate::sim::metrics::{wk_sections, wk_weight, Section};
use nalgebra::{Complex, DMatrix};

/// Weights of the performance vector z = [w_c·Wk(z̈s), w_s·zdef/zmax,
/// w_t·NDTL]; recorded in the gain file's design.
pub use crate::model::gain::PerformanceWeights as Weights;

/// Checks of [`Weights`].
pub trait ValidWeights {
    /// Every weight finite and in [0, 1e6], at least one > 0: the reason when not.
    fn validate(&self) -> Result<(), String>;
}

impl ValidWeights for Weights {
    /// Every weight finite and ≥ 0, at least one > 0: the reason when not.
    fn validate(&self) -> Result<(), String> {
        let all = [
            ("comfort", self.comfort),
            ("stroke", self.stroke),
            ("tyre_load", self.tyre_load),
            ("force", self.force),
        ];
        for (name, w) in all {
            if !(w.is_finite() && (0.0..=1e6).contains(&w)) {
                return Err(format!("weight {name} must be in [0, 1e6], got {w}"));
            }
        }
        if all.iter().all(|(_, w)| *w == 0.0) {
            return Err("at least one weight must be > 0".into());
        }
        Ok(())
    }
}

/// The sections of the Wk filter the weighted plant carries: all of
/// [`wk_sections`] but the 100 Hz low-pass.
pub fn wk_design_sections() -> Vec<Section> {
    let all = wk_sections();
    vec![all[0], all[2], all[3]]
}

/// |Wk| of the design filter ([`wk_design_sections`]) at `freq_hz`.
pub fn wk_design_weight(freq_hz: f64) -> f64 {
    let s = Complex::new(0.0, std::f64::consts::TAU * freq_hz);
    wk_design_sections()
        .iter()
        .fold(Complex::new(1.0, 0.0), |acc, sec| acc * sec.at(s))
        .norm()
}

/// Largest relative error | |Wk_design| / |Wk| − 1 | over `lo_hz..hi_hz`
/// (400 logarithmic points).
pub fn wk_approximation_error(lo_hz: f64, hi_hz: f64) -> f64 {
    crate::model::analysis::log_frequencies(lo_hz, hi_hz, 400)
        .into_iter()
        .map(|f| (wk_design_weight(f) / wk_weight(f) - 1.0).abs())
        .fold(0.0, f64::max)
}

/// A continuous single-input, single-output state-space system
/// ẋ = A·x + B·v, out = C·x + D·v.
#[derive(Debug, Clone, PartialEq)]
pub struct Siso {
    /// n×n.
    pub a: DMatrix<f64>,
    /// n×1.
    pub b: DMatrix<f64>,
    /// 1×n.
    pub c: DMatrix<f64>,
    /// Direct term.
    pub d: f64,
}

impl Siso {
    /// One section in the balanced form of the module documentation.
    pub fn section(sec: &Section) -> Self {
        let [b2, b1, b0] = sec.numerator;
        let w = sec.omega_rad_s;
        let q = sec.quality;
        Siso {
            a: DMatrix::from_row_slice(2, 2, &[0.0, w, -w, -w / q]),
            b: DMatrix::from_row_slice(2, 1, &[0.0, w]),
            c: DMatrix::from_row_slice(1, 2, &[(b0 - b2 * w * w) / (w * w), (b1 - b2 * w / q) / w]),
            d: b2,
        }
    }

    /// `self` followed by `next` (the output of `self` drives `next`).
    pub fn then(&self, next: &Siso) -> Self {
        let (n1, n2) = (self.a.nrows(), next.a.nrows());
        let mut a = DMatrix::zeros(n1 + n2, n1 + n2);
        a.view_mut((0, 0), (n1, n1)).copy_from(&self.a);
        a.view_mut((n1, n1), (n2, n2)).copy_from(&next.a);
        a.view_mut((n1, 0), (n2, n1))
            .copy_from(&(&next.b * &self.c));
        let mut b = DMatrix::zeros(n1 + n2, 1);
        b.view_mut((0, 0), (n1, 1)).copy_from(&self.b);
        b.view_mut((n1, 0), (n2, 1)).copy_from(&(&next.b * self.d));
        let mut c = DMatrix::zeros(1, n1 + n2);
        c.view_mut((0, 0), (1, n1)).copy_from(&(&self.c * next.d));
        c.view_mut((0, n1), (1, n2)).copy_from(&next.c);
        Siso {
            a,
            b,
            c,
            d: self.d * next.d,
        }
    }

    /// The complex gain at s (for checks).
    pub fn at(&self, s: Complex<f64>) -> Complex<f64> {
        let n = self.a.nrows();
        let m = DMatrix::<Complex<f64>>::from_fn(n, n, |r, c| {
            let a = Complex::new(self.a[(r, c)], 0.0);
            if r == c {
                s - a
            } else {
                -a
            }
        });
        let b = self.b.map(|v| Complex::new(v, 0.0));
        let x = m.lu().solve(&b).expect("s is not a pole");
        (self.c.map(|v| Complex::new(v, 0.0)) * x)[(0, 0)] + self.d
    }
}

/// The design Wk filter as one state-space system (six states).
pub fn wk_filter() -> Siso {
    let sections = wk_design_sections();
    let mut f = Siso::section(&sections[0]);
    for sec in &sections[1..] {
        f = f.then(&Siso::section(sec));
    }
    f
}

/// The continuous weighted plant of `vehicle` (its quarter car and damper):
/// states [x (4, eq. 7), Wk filter (6)], input u, road velocity ω,
/// measurements y = [zdef, żdef], z = [w_c·Wk(z̈s), w_s·zdef/zmax,
/// w_t·NDTL, w_f·u/((ms+mu)·g)]. Discretise with [`Plant::euler`].
pub fn weighted_plant(vehicle: &Vehicle, weights: &Weights) -> Plant {
    let sys = StateSpace::continuous(vehicle);
    let base = Plant::from_state_space(&sys);
    let wk = wk_filter();
    let nw = wk.a.nrows();
    let n = 4 + nw;
    // Body acceleration z̈s = Cacc·x + Dacc·u: row 1 of Cz and Dz.
    let c_acc = base.c_z.rows(0, 1).into_owned();
    let d_acc = base.d_z[(0, 0)];
    let mut a = DMatrix::zeros(n, n);
    a.view_mut((0, 0), (4, 4)).copy_from(&base.a);
    a.view_mut((4, 0), (nw, 4)).copy_from(&(&wk.b * &c_acc));
    a.view_mut((4, 4), (nw, nw)).copy_from(&wk.a);
    let mut b = DMatrix::zeros(n, 1);
    b.view_mut((0, 0), (4, 1)).copy_from(&base.b);
    b.view_mut((4, 0), (nw, 1)).copy_from(&(&wk.b * d_acc));
    let mut b_road = DMatrix::zeros(n, 1);
    b_road.view_mut((0, 0), (4, 1)).copy_from(&base.b_road);
    let mut c_y = DMatrix::zeros(2, n);
    c_y.view_mut((0, 0), (2, 4)).copy_from(&base.c_y);
    let mut c_z = DMatrix::zeros(4, n);
    // Wk(z̈s) = Cw·ξ + Dw·(Cacc·x + Dacc·u).
    c_z.view_mut((0, 0), (1, 4))
        .copy_from(&(&c_acc * (wk.d * weights.comfort)));
    c_z.view_mut((0, 4), (1, nw))
        .copy_from(&(&wk.c * weights.comfort));
    c_z.view_mut((1, 0), (2, 4)).copy_from(&base.c_z.rows(1, 2));
    for c in 0..4 {
        c_z[(1, c)] *= weights.stroke;
        c_z[(2, c)] *= weights.tyre_load;
    }
    let mut d_z = DMatrix::zeros(4, 1);
    d_z[(0, 0)] = weights.comfort * wk.d * d_acc;
    d_z[(3, 0)] = weights.force / vehicle.static_tyre_load_n();
    Plant {
        a,
        b,
        b_road,
        c_y,
        c_z,
        d_z,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_state_space_filter_is_the_design_sections_and_close_to_wk() {
        let f = wk_filter();
        assert_eq!(f.a.nrows(), 6);
        assert_eq!(f.d, 0.0);
        for hz in [0.3, 1.0, 2.0, 4.0, 8.0, 12.5, 30.0] {
            let s = Complex::new(0.0, std::f64::consts::TAU * hz);
            let got = f.at(s).norm();
            assert!((got / wk_design_weight(hz) - 1.0).abs() < 1e-9, "{hz} Hz");
        }
        // The dropped 100 Hz low-pass: within 0.1 % to 20 Hz, 3 % to 50 Hz.
        assert!(wk_approximation_error(0.1, 20.0) < 1e-3);
        assert!(wk_approximation_error(0.1, 50.0) < 0.035);
    }

    #[test]
    fn the_weighted_plant_keeps_the_lvdt_measurement_and_the_quarter_car() {
        let v = Vehicle::paper();
        let w = Weights {
            comfort: 1.0,
            stroke: 2.0,
            tyre_load: 3.0,
            force: 4.0,
        };
        let p = weighted_plant(&v, &w);
        let sys = StateSpace::continuous(&v);
        assert_eq!(p.states(), 10);
        assert_eq!(p.c_y.columns(4, 6).abs().max(), 0.0);
        assert_eq!(p.c_y[(0, 0)], 1.0);
        assert_eq!(p.c_y[(1, 2)], 1.0);
        assert_eq!(p.c_y[(1, 3)], -1.0);
        for r in 0..4 {
            for c in 0..4 {
                assert_eq!(p.a[(r, c)], sys.a[(r, c)]);
            }
            assert_eq!(p.a.row(r).columns(4, 6).abs().max(), 0.0);
        }
        assert_eq!(p.c_z[(1, 0)], 2.0 / v.quarter_car.max_deflection_m);
        assert!((p.c_z[(2, 1)] - 3.0 * sys.c_z[(2, 1)]).abs() < 1e-12);
        assert_eq!(p.d_z.rows(0, 3).abs().max(), 0.0);
        assert!((p.d_z[(3, 0)] * v.static_tyre_load_n() - 4.0).abs() < 1e-12);
        assert_eq!(p.c_z.row(3).abs().max(), 0.0);
    }
}
