//! Per-axle synthesis: Theorem 1 on each axle's corner of the full car
//! ([`Vehicle::axle_corner`]: its share of the body on its own wheel,
//! spring and tyre), with the comfort-weighted performance output of
//! [`crate::offline::weighting`], written as a per-axle gain file
//! ([`AxleGains`]). Each axle's gain carries its own certificate, checked on
//! its own corner model, and the weights it was made with.

use crate::files::gain::{utc_text, AxleGains, Design, GainFile};
use crate::model::analysis::{hinf_norm_dyn, spectral_radius_dyn};
use crate::model::full_car::Axle;
use crate::model::gain::OutputFeedbackGain;
use crate::model::vehicle::Vehicle;
use crate::offline::lmi::{Multipliers, Plant, HINF_TOLERANCE};
use crate::offline::synth::{
    certificate, synthesize_plants_from, unix_now_s, GainStructure, PlantSynthesis, SynthError,
    SynthOptions, WEIGHTED_FIRST_PASS_UNIT_EXPONENTS,
};
use crate::offline::weighting::{weighted_plant, ValidWeights, Weights};
use nalgebra::DMatrix;

/// What each axle is designed with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxleDesign {
    /// Weights of the front axle's z.
    pub front: Weights,
    /// Weights of the rear axle's z.
    pub rear: Weights,
    /// Td and ε (the same for both axles).
    pub options: SynthOptions,
}

impl AxleDesign {
    /// The weights of `axle`.
    pub fn weights(&self, axle: Axle) -> Weights {
        match axle {
            Axle::Front => self.front,
            Axle::Rear => self.rear,
        }
    }
}

/// The discrete weighted plant of `axle`'s corner of `vehicle` at `td_s`.
pub fn axle_plant(vehicle: &Vehicle, axle: Axle, weights: &Weights, td_s: f64) -> Plant {
    weighted_plant(&vehicle.axle_corner(axle), weights).euler(td_s)
}

/// Both axles' verified syntheses.
#[derive(Debug, Clone, PartialEq)]
pub struct AxleSyntheses {
    /// Front axle.
    pub front: PlantSynthesis,
    /// Rear axle.
    pub rear: PlantSynthesis,
}

impl AxleSyntheses {
    /// The synthesis of `axle`.
    pub fn for_axle(&self, axle: Axle) -> &PlantSynthesis {
        match axle {
            Axle::Front => &self.front,
            Axle::Rear => &self.rear,
        }
    }

    /// K of `axle`.
    pub fn gain(&self, axle: Axle) -> OutputFeedbackGain {
        self.for_axle(axle)
            .verification
            .gain
            .expect("a verified axle synthesis has a 1×2 gain")
    }
}

/// Solves (14) on each axle's weighted corner plant and verifies each on
/// its own plant ([`crate::offline::lmi::verify_plants`]).
pub fn synthesize_axles(
    vehicle: &Vehicle,
    design: &AxleDesign,
) -> Result<AxleSyntheses, SynthError> {
    let mut out = Vec::with_capacity(2);
    for axle in Axle::BOTH {
        let weights = design.weights(axle);
        weights
            .validate()
            .map_err(|e| SynthError::InvalidOption(format!("{} axle: {e}", axle.name())))?;
        let corner = vehicle.axle_corner(axle);
        corner
            .validate()
            .map_err(|(section, key, reason)| SynthError::InvalidVehicle {
                vertex: format!(" ({} axle corner)", axle.name()),
                section,
                key,
                reason,
            })?;
        let td = design.options.td_s;
        if !(td > 0.0 && td.is_finite()) {
            return Err(SynthError::InvalidOption(format!(
                "Td must be a finite number > 0 s, got {td}"
            )));
        }
        let plant = axle_plant(vehicle, axle, &weights, td);
        out.push(synthesize_plants_from(
            &[plant],
            &GainStructure::full(1, 2),
            design.options,
            &WEIGHTED_FIRST_PASS_UNIT_EXPONENTS,
        )?);
    }
    let rear = out.pop().expect("two axles");
    let front = out.pop().expect("two axles");
    Ok(AxleSyntheses { front, rear })
}

/// The per-axle gain file: each axle's K with its certificate and a design
/// naming the axle, its corner model (and fingerprint) and its weights.
pub fn axle_gain_file(vehicle: &Vehicle, design: &AxleDesign, s: &AxleSyntheses) -> AxleGains {
    let created = unix_now_s();
    let file = |axle: Axle| {
        let syn = s.for_axle(axle);
        let v = &syn.verification;
        let corner = vehicle.axle_corner(axle);
        GainFile {
            k: s.gain(axle).as_array(),
            td_s: design.options.td_s,
            source: "synth".into(),
            certificate: Some(certificate(v, &syn.solver_status)),
            design: Some(Design {
                eps1: design.options.eps.eps1,
                eps2: design.options.eps.eps2,
                vehicle_fingerprint: corner.fingerprint(),
                vehicle: corner,
                vertices: Vec::new(),
                created_unix_s: created,
                created_utc: utc_text(created),
                solve_ms: syn.solve_ms,
                tool: format!(
                    "damper-lab {} (clarabel, LMI (14), Wk-weighted z)",
                    env!("CARGO_PKG_VERSION")
                ),
                axle: Some(axle),
                weights: Some(design.weights(axle)),
            }),
        }
    };
    AxleGains {
        front: file(Axle::Front),
        rear: file(Axle::Rear),
    }
}

/// What [`check_axle_gain`] found for one axle of a gain file.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AxleCheck {
    /// The axle.
    pub axle: Axle,
    /// γ of the file's certificate.
    pub gamma: f64,
    /// Spectral radius of the closed loop on the axle's weighted plant.
    pub spectral_radius: f64,
    /// H∞ norm of that closed loop (must be ≤ γ).
    pub hinf_norm: f64,
    /// Every failed check, in words; empty when the certificate holds.
    pub failures: Vec<String>,
}

impl AxleCheck {
    /// Whether every check passed.
    pub fn passed(&self) -> bool {
        self.failures.is_empty()
    }
}

/// Re-checks one axle's gain of a file without trusting it: the design's
/// vehicle must be `vehicle`'s corner of that axle (same fingerprint), and
/// on the weighted plant rebuilt from it and the recorded weights the
/// closed loop must be stable with an H∞ norm at most the certificate's γ.
pub fn check_axle_gain(vehicle: &Vehicle, axle: Axle, file: &GainFile) -> AxleCheck {
    let mut failures = Vec::new();
    let corner = vehicle.axle_corner(axle);
    let (gamma, weights) = match (&file.certificate, &file.design) {
        (Some(c), Some(d)) => {
            if d.vehicle_fingerprint != corner.fingerprint() || d.vehicle != corner {
                failures.push(format!(
                    "{} gain: designed for vehicle {}, the {} corner of this vehicle is {}",
                    axle.name(),
                    d.vehicle_fingerprint,
                    axle.name(),
                    corner.fingerprint()
                ));
            }
            if d.axle != Some(axle) {
                failures.push(format!(
                    "{} gain: its design names another axle",
                    axle.name()
                ));
            }
            (c.gamma, d.weights)
        }
        _ => {
            failures.push(format!("{} gain: no certificate or design", axle.name()));
            (f64::NAN, None)
        }
    };
    let Some(weights) = weights else {
        failures.push(format!("{} gain: no weights in its design", axle.name()));
        return AxleCheck {
            axle,
            gamma,
            spectral_radius: f64::NAN,
            hinf_norm: f64::NAN,
            failures,
        };
    };
    let plant = axle_plant(vehicle, axle, &weights, file.td_s);
    let k = DMatrix::from_row_slice(1, 2, &file.k);
    let cl = plant.closed_loop(&k);
    let radius = spectral_radius_dyn(&cl.a);
    let hinf = hinf_norm_dyn(&cl, file.td_s).norm;
    if !(radius < 1.0) {
        failures.push(format!(
            "{} gain: the closed loop is not stable (spectral radius {radius:.9})",
            axle.name()
        ));
    }
    if !(hinf <= gamma * (1.0 + HINF_TOLERANCE)) {
        failures.push(format!(
            "{} gain: the closed-loop H∞ norm is {hinf:.6}, above γ = {gamma:.6}",
            axle.name()
        ));
    }
    AxleCheck {
        axle,
        gamma,
        spectral_radius: radius,
        hinf_norm: hinf,
        failures,
    }
}

/// [`Multipliers`] the axle designs use unless told otherwise: the paper's.
pub const AXLE_MULTIPLIERS: Multipliers = Multipliers::PAPER;

/// One candidate of [`search_weights`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct WeightTrial {
    /// Front weights.
    pub front: Weights,
    /// Rear weights.
    pub rear: Weights,
    /// Front and rear K, when both syntheses were certified.
    pub k: Option<[[f64; 2]; 2]>,
    /// Worst ratio to 0 A (verdict a) on the bench.
    pub worst_ratio: f64,
    /// Mean Wk heave ratio on the bench.
    pub mean_wk_ratio: f64,
    /// Roads where a fixed current is as good on both axes (verdict b).
    pub dominated_roads: usize,
    /// The search's objective (lower is better; infinite without a gain).
    pub objective: f64,
}

/// The result of [`search_weights`].
#[derive(Debug, Clone)]
pub struct WeightSearch {
    /// The best design.
    pub design: AxleDesign,
    /// Its certified syntheses.
    pub syntheses: AxleSyntheses,
    /// Every candidate, in the order tried.
    pub trials: Vec<WeightTrial>,
}

/// The search's objective of a bench score: 100 per unit of the worst
/// ratio above 1, one per road where a fixed current is as good on both
/// axes, plus the mean Wk heave ratio (which breaks ties towards comfort).
pub fn objective(s: &crate::offline::ride::BenchScore) -> f64 {
    100.0 * (s.never_worse.worst_ratio - 1.0).max(0.0)
        + s.beyond_front.dominated_roads as f64
        + s.mean_wk_ratio()
}

/// The force weights the search starts from: 10^1 … 10^2.5 in quarter
/// decades (below 10 the gain is the unweighted H∞ optimum, far from
/// passive; above 300 it is passive to four digits).
pub fn force_grid() -> Vec<f64> {
    (0..=6).map(|i| 10f64.powf(1.0 + 0.25 * i as f64)).collect()
}

/// Chooses the weights by the full car's ride on `bench`: every
/// candidate's gains come out of the LMI with a passing certificate (a
/// candidate whose synthesis fails is skipped); the search only picks the
/// weights. Comfort stays 1. The force weight (both axles) runs over
/// [`force_grid`]; then the stroke and the tyre-load weights over
/// {0.3, 1, 3} at the best force weight; then each axle's force weight on
/// its own in eighth-decade steps until no step improves [`objective`].
pub fn search_weights(
    vehicle: &Vehicle,
    bench: &crate::offline::ride::Bench,
    options: SynthOptions,
    mut progress: impl FnMut(&WeightTrial),
) -> Result<WeightSearch, SynthError> {
    type Best = Option<(f64, AxleDesign, AxleSyntheses)>;
    let mut trials = Vec::new();
    let mut best: Best = None;
    let mut attempt = |front: Weights, rear: Weights, best: &mut Best| -> bool {
        let design = AxleDesign {
            front,
            rear,
            options,
        };
        let mut trial = WeightTrial {
            front,
            rear,
            k: None,
            worst_ratio: f64::NAN,
            mean_wk_ratio: f64::NAN,
            dominated_roads: 0,
            objective: f64::INFINITY,
        };
        let mut improved = false;
        if let Ok(s) = synthesize_axles(vehicle, &design) {
            let (f, r) = (s.gain(Axle::Front), s.gain(Axle::Rear));
            let score = bench.score(vehicle, f, r);
            trial.k = Some([f.as_array(), r.as_array()]);
            trial.worst_ratio = score.never_worse.worst_ratio;
            trial.mean_wk_ratio = score.mean_wk_ratio();
            trial.dominated_roads = score.beyond_front.dominated_roads;
            trial.objective = objective(&score);
            if best.as_ref().is_none_or(|(b, _, _)| trial.objective < *b) {
                *best = Some((trial.objective, design, s));
                improved = true;
            }
        }
        progress(&trial);
        trials.push(trial);
        improved
    };
    let base = |force: f64| Weights {
        comfort: 1.0,
        stroke: 0.0,
        tyre_load: 0.0,
        force,
    };
    for force in force_grid() {
        let w = base(force);
        attempt(w, w, &mut best);
    }
    if best.is_none() {
        return Err(SynthError::Infeasible {
            status: "no weight of the grid gave certified gains".into(),
            eps1: options.eps.eps1,
            eps2: options.eps.eps2,
        });
    }
    let centre = |best: &Best| best.as_ref().expect("best").1.front;
    for stroke in [0.3, 1.0, 3.0] {
        let w = Weights {
            stroke,
            ..centre(&best)
        };
        attempt(w, w, &mut best);
    }
    for tyre_load in [0.3, 1.0, 3.0] {
        let w = Weights {
            tyre_load,
            ..centre(&best)
        };
        attempt(w, w, &mut best);
    }
    // Each axle's force weight on its own.
    let step = 0.125;
    loop {
        let d = best.as_ref().expect("best").1;
        let mut improved = false;
        for (front_step, rear_step) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
            let f = Weights {
                force: d.front.force * 10f64.powf(front_step * step),
                ..d.front
            };
            let r = Weights {
                force: d.rear.force * 10f64.powf(rear_step * step),
                ..d.rear
            };
            if attempt(f, r, &mut best) {
                improved = true;
                break;
            }
        }
        if !improved {
            break;
        }
    }
    let (_, design, syntheses) = best.expect("best");
    Ok(WeightSearch {
        design,
        syntheses,
        trials,
    })
}
