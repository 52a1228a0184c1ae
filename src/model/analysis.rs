//! Closed-loop analysis that trusts no solver: poles, damping ratios,
//! spectral radius and the H∞ norm of a discrete system, computed from the
//! matrices alone. `damper-lab synth` uses it to check every gain before it is
//! written, `damper-lab analyze` to report on any gain file.
//!
//! The H∞ norm of x⁺ = A·x + B·ω, z = C·x (single input ω, so the norm is the
//! peak over frequency of the Euclidean norm of the response vector
//! C·(e^{jθ}I − A)⁻¹·B) is found by a dense logarithmic sweep of θ over
//! (0, π] followed by golden-section refinement around the best points of the
//! sweep. With Td = 1 ms the interesting dynamics sit at θ ≈ 1e-3…1e-1, where a
//! linear grid would be blind; the logarithmic grid puts ~ 700 points per
//! decade there.

use crate::model::state_space::ClosedLoop;
use nalgebra::{Complex, DMatrix, Matrix3x4, Matrix4, Vector4};

type C64 = Complex<f64>;

/// One pole of a discrete system with its continuous-time equivalent
/// s = ln(z)/Td.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Pole {
    /// Real part of the discrete pole z.
    pub re: f64,
    /// Imaginary part of z.
    pub im: f64,
    /// |z|: below 1 for a stable pole.
    pub magnitude: f64,
    /// Natural frequency of the continuous equivalent, Hz.
    pub natural_frequency_hz: f64,
    /// Damping ratio of the continuous equivalent (1 for a real stable pole).
    pub damping_ratio: f64,
}

/// Discrete poles (eigenvalues of A), sorted by natural frequency.
pub fn poles(a: &Matrix4<f64>, td_s: f64) -> Vec<Pole> {
    let mut out: Vec<Pole> = a
        .complex_eigenvalues()
        .iter()
        .map(|z| {
            let s = z.ln() / td_s;
            let wn = s.norm();
            Pole {
                re: z.re,
                im: z.im,
                magnitude: z.norm(),
                natural_frequency_hz: wn / (2.0 * std::f64::consts::PI),
                damping_ratio: if wn > 0.0 { -s.re / wn } else { 1.0 },
            }
        })
        .collect();
    out.sort_by(|p, q| {
        p.natural_frequency_hz
            .total_cmp(&q.natural_frequency_hz)
            .then(p.im.total_cmp(&q.im))
    });
    out
}

/// Largest eigenvalue modulus of A: below 1 means the discrete loop is stable.
pub fn spectral_radius(a: &Matrix4<f64>) -> f64 {
    a.complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max)
}

/// The response vector C·(e^{jθ}I − A)⁻¹·B at normalised frequency θ (rad per
/// sample). `None` where (e^{jθ}I − A) is singular (a pole on the unit circle).
pub fn response(sys: &ClosedLoop, theta: f64) -> Option<[C64; 3]> {
    let z = C64::from_polar(1.0, theta);
    let m: Matrix4<C64> = Matrix4::from_fn(|r, c| {
        let a = C64::new(sys.a[(r, c)], 0.0);
        if r == c {
            z - a
        } else {
            -a
        }
    });
    let b: Vector4<C64> = sys.b.map(|v| C64::new(v, 0.0));
    let x = m.lu().solve(&b)?;
    let c: Matrix3x4<C64> = sys.c.map(|v| C64::new(v, 0.0));
    let zv = c * x;
    if zv.iter().any(|v| !v.re.is_finite() || !v.im.is_finite()) {
        return None;
    }
    Some([zv[0], zv[1], zv[2]])
}

/// Which outputs a gain measure looks at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    /// All of z: the norm the LMI bounds by γ.
    All,
    /// One entry of z (0: body acceleration, 1: deflection / zmax, 2: NDTL).
    One(usize),
}

fn gain_at(sys: &ClosedLoop, theta: f64, output: Output) -> f64 {
    match response(sys, theta) {
        None => f64::INFINITY,
        Some(z) => match output {
            Output::All => z.iter().map(|v| v.norm_sqr()).sum::<f64>().sqrt(),
            Output::One(i) => z[i].norm(),
        },
    }
}

/// The peak found by [`hinf_norm`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct HinfPeak {
    /// The peak gain over frequency (infinite for an unstable system).
    pub norm: f64,
    /// Where it is, Hz (θ / (2π·Td)).
    pub frequency_hz: f64,
}

/// Points of the logarithmic sweep over (0, π]. 4 000 points from
/// θ = 1e-6 to π: about 650 per decade.
pub const SWEEP_POINTS: usize = 4000;

/// H∞ norm of a discrete system (sweep and refinement; see the module
/// documentation). Infinite when the system is not stable (spectral radius
/// ≥ 1), because the norm is then not defined by the frequency response.
pub fn hinf_norm(sys: &ClosedLoop, td_s: f64, output: Output) -> HinfPeak {
    if spectral_radius(&sys.a) >= 1.0 {
        return HinfPeak {
            norm: f64::INFINITY,
            frequency_hz: f64::NAN,
        };
    }
    sweep_peak(|theta| gain_at(sys, theta, output), td_s)
}

/// The peak over θ ∈ [0, π] of `gain_at(θ)`: the logarithmic sweep of
/// [`SWEEP_POINTS`] points from θ = 1e-6, then golden-section refinement
/// around the three highest local maxima, so a narrow resonance next to a
/// broad one is not lost. Shared by [`hinf_norm`] and [`hinf_norm_dyn`].
fn sweep_peak(gain_at: impl Fn(f64) -> f64, td_s: f64) -> HinfPeak {
    let log_lo = 1e-6f64.ln();
    let log_hi = std::f64::consts::PI.ln();
    let theta_at =
        |i: usize| (log_lo + (log_hi - log_lo) * i as f64 / (SWEEP_POINTS - 1) as f64).exp();
    let values: Vec<f64> = (0..SWEEP_POINTS).map(|i| gain_at(theta_at(i))).collect();
    let mut maxima: Vec<usize> = (0..SWEEP_POINTS)
        .filter(|&i| {
            let left = if i == 0 {
                f64::NEG_INFINITY
            } else {
                values[i - 1]
            };
            let right = if i + 1 == SWEEP_POINTS {
                f64::NEG_INFINITY
            } else {
                values[i + 1]
            };
            values[i] >= left && values[i] >= right
        })
        .collect();
    maxima.sort_by(|&i, &j| values[j].total_cmp(&values[i]));
    maxima.truncate(3);
    let mut best = HinfPeak {
        norm: gain_at(0.0),
        frequency_hz: 0.0,
    };
    for i in maxima {
        let lo = theta_at(i.saturating_sub(1)).ln();
        let hi = theta_at((i + 1).min(SWEEP_POINTS - 1)).ln();
        let (theta, norm) = golden_max(|lt| gain_at(lt.exp()), lo, hi);
        let theta = theta.exp();
        let (theta, norm) = if values[i] > norm {
            (theta_at(i), values[i])
        } else {
            (theta, norm)
        };
        if norm > best.norm {
            best = HinfPeak {
                norm,
                frequency_hz: theta / (2.0 * std::f64::consts::PI * td_s),
            };
        }
    }
    best
}

/// A discrete linear system of any size, x⁺ = A·x + B·ω, z = C·x: the
/// closed loops of the weighted (augmented) and full-car plants, whose state
/// is larger than the quarter car's four.
#[derive(Debug, Clone, PartialEq)]
pub struct DynLoop {
    /// State matrix, n×n.
    pub a: DMatrix<f64>,
    /// Disturbance input matrix, n×m.
    pub b: DMatrix<f64>,
    /// Output matrix, p×n.
    pub c: DMatrix<f64>,
}

/// Largest eigenvalue modulus of a square matrix of any size.
pub fn spectral_radius_dyn(a: &DMatrix<f64>) -> f64 {
    a.complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max)
}

/// The response matrix C·(e^{jθ}I − A)⁻¹·B (p×m) at θ rad per sample;
/// `None` where e^{jθ}I − A is singular.
pub fn response_dyn(sys: &DynLoop, theta: f64) -> Option<DMatrix<C64>> {
    let z = C64::from_polar(1.0, theta);
    let n = sys.a.nrows();
    let m = DMatrix::<C64>::from_fn(n, n, |r, c| {
        let a = C64::new(sys.a[(r, c)], 0.0);
        if r == c {
            z - a
        } else {
            -a
        }
    });
    let b = sys.b.map(|v| C64::new(v, 0.0));
    let x = m.lu().solve(&b)?;
    let out = sys.c.map(|v| C64::new(v, 0.0)) * x;
    out.iter()
        .all(|v| v.re.is_finite() && v.im.is_finite())
        .then_some(out)
}

/// Largest singular value of the response at θ (the Euclidean norm of the
/// response vector for a single input); infinite where it does not exist.
fn gain_at_dyn(sys: &DynLoop, theta: f64) -> f64 {
    match response_dyn(sys, theta) {
        None => f64::INFINITY,
        Some(r) if r.ncols() == 1 => r.iter().map(|v| v.norm_sqr()).sum::<f64>().sqrt(),
        Some(r) => r.singular_values().iter().copied().fold(0.0, f64::max),
    }
}

/// H∞ norm of a discrete system of any size, from all its inputs to all its
/// outputs, by the same sweep as [`hinf_norm`]. Infinite when the system is
/// not stable.
pub fn hinf_norm_dyn(sys: &DynLoop, td_s: f64) -> HinfPeak {
    if spectral_radius_dyn(&sys.a) >= 1.0 {
        return HinfPeak {
            norm: f64::INFINITY,
            frequency_hz: f64::NAN,
        };
    }
    sweep_peak(|theta| gain_at_dyn(sys, theta), td_s)
}

/// Golden-section search for the maximum of a unimodal f on [lo, hi].
fn golden_max(f: impl Fn(f64) -> f64, mut lo: f64, mut hi: f64) -> (f64, f64) {
    let ratio = (5f64.sqrt() - 1.0) / 2.0;
    let mut x1 = hi - ratio * (hi - lo);
    let mut x2 = lo + ratio * (hi - lo);
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..60 {
        if f1 > f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - ratio * (hi - lo);
            f1 = f(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + ratio * (hi - lo);
            f2 = f(x2);
        }
    }
    if f1 > f2 {
        (x1, f1)
    } else {
        (x2, f2)
    }
}

/// |z_i(jω)/ω(jω)| at the given frequencies (Hz) for each of the three
/// performance outputs: the Bode magnitude `analyze` plots.
pub fn magnitude_response(sys: &ClosedLoop, td_s: f64, frequencies_hz: &[f64]) -> Vec<[f64; 3]> {
    frequencies_hz
        .iter()
        .map(|f| {
            let theta = 2.0 * std::f64::consts::PI * f * td_s;
            match response(sys, theta) {
                Some(z) => [z[0].norm(), z[1].norm(), z[2].norm()],
                None => [f64::INFINITY; 3],
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3x4;

    /// A lightly damped oscillator, discretised exactly (zero-order hold),
    /// whose peak is the continuous one to O((ω·Td)²). Forward Euler would not
    /// do here: it takes ≈ Td·ωn/2 off the damping ratio.
    fn oscillator(td: f64, wn: f64, zeta: f64) -> ClosedLoop {
        let mut ac = Matrix4::zeros();
        ac[(0, 1)] = 1.0;
        ac[(1, 0)] = -wn * wn;
        ac[(1, 1)] = -2.0 * zeta * wn;
        // Two decoupled, fast, stable states keep the system 4×4.
        ac[(2, 2)] = -50.0;
        ac[(3, 3)] = -80.0;
        let a = (ac * td).exp();
        let bc = Vector4::new(0.0, 1.0, 0.0, 0.0);
        let b = ac.try_inverse().unwrap() * (a - Matrix4::identity()) * bc;
        let mut c = Matrix3x4::zeros();
        c[(0, 0)] = wn * wn;
        ClosedLoop { a, b, c }
    }

    #[test]
    fn peak_of_a_resonance_matches_the_analytic_value() {
        // Continuous peak of wn²/(s² + 2ζwn s + wn²): 1/(2ζ√(1−ζ²)) at
        // wn√(1−2ζ²). At Td = 0.1 ms the Euler model is within 0.5 %.
        let (td, wn, zeta) = (1e-4, 2.0 * std::f64::consts::PI * 5.0, 0.02);
        let peak = hinf_norm(&oscillator(td, wn, zeta), td, Output::All);
        let expected = 1.0 / (2.0 * zeta * (1.0 - zeta * zeta).sqrt());
        assert!(
            (peak.norm - expected).abs() / expected < 5e-3,
            "{} vs {expected}",
            peak.norm
        );
        let f_peak = wn * (1.0 - 2.0 * zeta * zeta).sqrt() / (2.0 * std::f64::consts::PI);
        assert!(
            (peak.frequency_hz - f_peak).abs() < 0.02,
            "{}",
            peak.frequency_hz
        );
    }

    #[test]
    fn sweep_is_not_fooled_by_a_narrow_resonance() {
        // ζ = 0.001: the peak is 500 and only ~0.03 Hz wide.
        let (td, wn, zeta) = (1e-4, 2.0 * std::f64::consts::PI * 12.3, 0.001);
        let peak = hinf_norm(&oscillator(td, wn, zeta), td, Output::All);
        let expected = 1.0 / (2.0 * zeta);
        assert!(
            (peak.norm - expected).abs() / expected < 0.02,
            "{}",
            peak.norm
        );
    }

    #[test]
    fn unstable_system_has_no_finite_norm() {
        let mut sys = oscillator(1e-3, 30.0, 0.1);
        sys.a[(3, 3)] = 1.01;
        assert!(spectral_radius(&sys.a) > 1.0);
        assert!(hinf_norm(&sys, 1e-3, Output::All).norm.is_infinite());
    }

    #[test]
    fn poles_give_frequency_and_damping_of_the_continuous_model() {
        let (td, wn, zeta) = (1e-4, 2.0 * std::f64::consts::PI * 5.0, 0.2);
        let p = poles(&oscillator(td, wn, zeta).a, td);
        let osc = p.iter().find(|p| p.im > 0.0).unwrap();
        assert!((osc.natural_frequency_hz - 5.0).abs() < 0.05, "{osc:?}");
        assert!((osc.damping_ratio - zeta).abs() < 0.01, "{osc:?}");
    }
}

/// What `damper-lab analyze` reports for one linear loop.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LoopReport {
    /// Discrete poles of the loop, sorted by natural frequency.
    pub poles: Vec<Pole>,
    /// Largest pole modulus (below 1: stable).
    pub spectral_radius: f64,
    /// H∞ norm from road velocity to all of z (the norm γ bounds).
    pub hinf: HinfPeak,
    /// H∞ norm to each output: body acceleration, deflection/zmax, NDTL.
    pub hinf_per_output: [HinfPeak; 3],
}

impl LoopReport {
    /// Analyses one discrete loop with sample time `td_s`, s.
    pub fn of(sys: &ClosedLoop, td_s: f64) -> Self {
        LoopReport {
            poles: poles(&sys.a, td_s),
            spectral_radius: spectral_radius(&sys.a),
            hinf: hinf_norm(sys, td_s, Output::All),
            hinf_per_output: [0, 1, 2].map(|i| hinf_norm(sys, td_s, Output::One(i))),
        }
    }
}

/// Passive (u = 0, the damper's linear a3·v part only) against the closed
/// loop with K, both Euler-discretised at `td_s`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GainReport {
    /// The gain analysed, [K₁ (N/m), K₂ (N·s/m)].
    pub k: [f64; 2],
    /// Sample time of the Euler model, s.
    pub td_s: f64,
    /// The open loop (u = 0).
    pub passive: LoopReport,
    /// The loop closed with u = K·y.
    pub closed_loop: LoopReport,
}

/// Euler model of `vehicle` at `td_s` (s), its passive and closed loops with
/// `gain` analysed: what `damper-lab analyze` reports.
pub fn analyze_gain(
    vehicle: &crate::model::vehicle::Vehicle,
    gain: &crate::model::gain::OutputFeedbackGain,
    td_s: f64,
) -> GainReport {
    let sys = crate::model::state_space::StateSpace::continuous(vehicle).euler(td_s);
    GainReport {
        k: gain.as_array(),
        td_s,
        passive: LoopReport::of(&sys.open_loop(), td_s),
        closed_loop: LoopReport::of(&sys.closed_loop(gain), td_s),
    }
}

/// Logarithmically spaced frequencies, Hz.
pub fn log_frequencies(lo_hz: f64, hi_hz: f64, points: usize) -> Vec<f64> {
    let (a, b) = (lo_hz.ln(), hi_hz.ln());
    (0..points)
        .map(|i| (a + (b - a) * i as f64 / (points.max(2) - 1) as f64).exp())
        .collect()
}
