//! The scorecard of `damper-lab evaluate`: controllers on the full car
//! (`sim::full_car`) over a fixed matrix of roads, against the same MR damper
//! at fixed currents.
//!
//! * Roads ([`road_matrix`]), all built by the scenario code of
//!   `damper-lab sim --full-car` ([`Scenario::build_full_car`]): the
//!   eq. (25) bump on both tracks, the left and the right track and the
//!   pothole on the left track at 30 km/h (and at 20 and 50 km/h in the full
//!   matrix), 4 s each; ISO 8608 class B and C at 40, 60 and 90 km/h, 10 s
//!   each, on seeds 1–5 (or the held-out seeds 6–8). The figures of an ISO
//!   road are the means over its seeds.
//! * Controllers ([`Candidate`]): a `[Controller; 4]` (FL, FR, RL, RR) with a
//!   name. The fixed-setting front is the damper at 0, 0.1, …, 1.8 A; the
//!   others are scored against it: the paper's K at every corner, gain sets
//!   (shared or per axle) and skyhook per corner (the anchor: it uses the
//!   body velocity above its corner, which `FullCar::measure` gives and an
//!   LVDT does not).
//! * Metrics per road: rms and ISO 2631 Wk-weighted heave acceleration, rms
//!   pitch and roll acceleration, max stroke (max |deflection| over the four
//!   corners), max NDTL (over the four corners) and coil power, from
//!   [`crate::sim::full_car::FullCarMetrics`]; ratios to the 0 A damper.
//! * Two verdicts per scored controller, computed from the figures:
//!   (a) never worse than the soft damper: every ratio of heave, Wk heave,
//!   pitch and roll at most 1.000 on every road ([`NeverWorse`]);
//!   (b) beyond the fixed-setting front: on no road does a fixed current do
//!   at least as well on both of the road's two axes, Wk heave and max
//!   stroke on the bumps and the pothole, Wk heave and max NDTL on the ISO
//!   roads ([`BeyondFront`]).
//!
//! Pure: no I/O and no clock; runs are spread over `threads` scoped threads
//! by road, and the results do not depend on how many.

use crate::core::control::{Controller, OutputFeedbackGain};
use crate::files::gain::GainSet;
use crate::model::damper::MrDamper;
use crate::model::full_car::{Axle, Corner, FullCarParams};
use crate::model::vehicle::MrDamperParams;
use crate::sim::full_car::{
    simulate_full_car, FullCarMetrics, FullCarSimOptions, FullCarSummary, RoadTracks, Side,
};
use crate::sim::road::RoadError;
use crate::sim::scenario::{FullCarRoad, Scenario, ScenarioKind};
use serde::Serialize;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Control period of the scorecard, s (1 ms, the daemon's).
pub const TD_S: f64 = 1e-3;

/// The seeds of the ISO 8608 roads the scorecard is made on.
pub const DESIGN_SEEDS: [u64; 5] = [1, 2, 3, 4, 5];

/// Seeds kept out of any design, for checking a controller chosen on
/// [`DESIGN_SEEDS`].
pub const HELD_OUT_SEEDS: [u64; 3] = [6, 7, 8];

/// Sky damping of the skyhook anchor, N·s/m (about 0.7 of the critical
/// damping of a front corner's 215 kg on 10 kN/m, 2·√(k·m) ≈ 2.9 kN·s/m).
pub const SKYHOOK_SKY_DAMPING_NS_PER_M: f64 = 2000.0;

/// The fixed currents of the front: 0, 0.1, …, 1.8 A (the damper's range).
pub fn fixed_currents_a() -> Vec<f64> {
    (0..=18).map(|i| f64::from(i) / 10.0).collect()
}

/// Which roads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Matrix {
    /// Bumps (both, left, right) and the pothole (left) at 20, 30 and
    /// 50 km/h; ISO 8608 B and C at 40, 60 and 90 km/h.
    Full,
    /// A few roads for a fast check: the bump on the left track and the
    /// pothole at 30 km/h, class B at 60 km/h on the first seed only.
    Quick,
}

/// The two axes a road's front is drawn on besides Wk heave.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum SecondAxis {
    /// Max stroke, m (bumps and potholes).
    #[serde(rename = "max_stroke_m")]
    MaxStroke,
    /// Max NDTL (ISO roads).
    #[serde(rename = "max_ndtl")]
    MaxNdtl,
}

impl SecondAxis {
    /// The field name in [`Score`] (and in JSON).
    pub fn name(self) -> &'static str {
        match self {
            SecondAxis::MaxStroke => "max_stroke_m",
            SecondAxis::MaxNdtl => "max_ndtl",
        }
    }
}

/// One realisation of a road: the two tracks and how long to drive them.
#[derive(Debug, Clone, PartialEq)]
pub struct Realisation {
    /// The ISO 8608 seed (None for a bump or a pothole).
    pub seed: Option<u64>,
    /// The left and right tracks.
    pub tracks: RoadTracks,
    /// Simulated time, s.
    pub duration_s: f64,
}

/// A road of the scorecard: an obstacle at a speed, or an ISO class at a
/// speed with its seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct RoadCase {
    /// E.g. `bump left 30 km/h`, `pothole left 30 km/h`, `ISO B 60 km/h`.
    pub name: String,
    /// The axis beside Wk heave in verdict (b).
    pub second_axis: SecondAxis,
    /// Vehicle speed, km/h.
    pub speed_kmh: f64,
    /// The realisations whose figures are averaged (one for an obstacle).
    pub realisations: Vec<Realisation>,
}

impl RoadCase {
    /// A bump or pothole road (as opposed to an ISO 8608 road).
    pub fn is_obstacle(&self) -> bool {
        self.second_axis == SecondAxis::MaxStroke
    }
}

/// The road matrix, built with [`Scenario::build_full_car`] (the roads of
/// `damper-lab sim --full-car`: the bump and the pothole reached at t = 0,
/// 4 s; ISO 8608 10 s) for the car `params`, with the ISO seeds `seeds`.
pub fn road_matrix(
    params: &FullCarParams,
    matrix: Matrix,
    seeds: &[u64],
) -> Result<Vec<RoadCase>, RoadError> {
    let scenario = |kind, class: &str, speed_kmh, seed| Scenario {
        scenario: kind,
        class: class.to_string(),
        speed_kmh: Some(speed_kmh),
        duration: None,
        seed,
        road_csv: None,
    };
    let obstacle = |speed_kmh: f64, side: Side, pothole: bool| -> Result<RoadCase, RoadError> {
        let built = scenario(ScenarioKind::Bump, "A", speed_kmh, 1)
            .build_full_car(params, FullCarRoad { side, pothole })?;
        Ok(RoadCase {
            name: format!("{} {} {speed_kmh:.0} km/h", built.road, side.name()),
            second_axis: SecondAxis::MaxStroke,
            speed_kmh,
            realisations: vec![Realisation {
                seed: None,
                tracks: built.tracks,
                duration_s: built.duration_s,
            }],
        })
    };
    let iso = |class: &str, speed_kmh: f64, seeds: &[u64]| -> Result<RoadCase, RoadError> {
        let realisations = seeds
            .iter()
            .map(|&seed| {
                let built = scenario(ScenarioKind::Iso8608, class, speed_kmh, seed)
                    .build_full_car(
                        params,
                        FullCarRoad {
                            side: Side::Both,
                            pothole: false,
                        },
                    )?;
                Ok(Realisation {
                    seed: Some(seed),
                    tracks: built.tracks,
                    duration_s: built.duration_s,
                })
            })
            .collect::<Result<Vec<_>, RoadError>>()?;
        Ok(RoadCase {
            name: format!("ISO {class} {speed_kmh:.0} km/h"),
            second_axis: SecondAxis::MaxNdtl,
            speed_kmh,
            realisations,
        })
    };
    if seeds.is_empty() {
        return Err(RoadError::Invalid("the ISO 8608 roads need a seed".into()));
    }
    let mut roads = Vec::new();
    match matrix {
        Matrix::Quick => {
            roads.push(obstacle(30.0, Side::Left, false)?);
            roads.push(obstacle(30.0, Side::Left, true)?);
            roads.push(iso("B", 60.0, &seeds[..1])?);
        }
        Matrix::Full => {
            for speed in [30.0, 20.0, 50.0] {
                for side in [Side::Both, Side::Left, Side::Right] {
                    roads.push(obstacle(speed, side, false)?);
                }
                roads.push(obstacle(speed, Side::Left, true)?);
            }
            for class in ["B", "C"] {
                for speed in [40.0, 60.0, 90.0] {
                    roads.push(iso(class, speed, seeds)?);
                }
            }
        }
    }
    Ok(roads)
}

/// A controller to score: one [`Controller`] per corner (FL, FR, RL, RR).
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// How the scorecard names it.
    pub name: String,
    /// The corners' controllers, [`Corner::ALL`] order.
    pub controllers: [Controller; 4],
}

impl Candidate {
    /// The damper at a fixed current at every corner: `passive 0.3 A`.
    pub fn passive(current_a: f64) -> Self {
        Candidate {
            name: format!("passive {current_a:.1} A"),
            controllers: [Controller::Passive { current_a }; 4],
        }
    }

    /// One semi-active gain at every corner (eq. 12–13 with `damper`'s
    /// inverse model).
    pub fn semi_active(name: &str, gain: OutputFeedbackGain, damper: &MrDamperParams) -> Self {
        Candidate {
            name: name.to_string(),
            controllers: [Controller::SemiActive {
                gain,
                damper: MrDamper::new(*damper),
            }; 4],
        }
    }

    /// The paper's K (eq. 12) at every corner, named `paper K`.
    pub fn paper_k(damper: &MrDamperParams) -> Self {
        Self::semi_active("paper K", OutputFeedbackGain::PAPER, damper)
    }

    /// A gain file's gains: shared, every corner runs it; per axle, each
    /// corner its axle's ([`Corner::axle`]).
    pub fn gain_set(name: &str, gains: &GainSet, damper: &MrDamperParams) -> Self {
        let damper = MrDamper::new(*damper);
        Candidate {
            name: name.to_string(),
            controllers: Corner::ALL.map(|c| Controller::SemiActive {
                gain: gains.for_axle(c.axle()).gain(),
                damper,
            }),
        }
    }

    /// Semi-active skyhook on the body velocity above each corner, with
    /// one sky damping per axle: `skyhook 535/836 N·s/m`; the same on both
    /// axles is [`Candidate::skyhook`].
    pub fn skyhook_per_axle(
        front_ns_per_m: f64,
        rear_ns_per_m: f64,
        damper: &MrDamperParams,
    ) -> Self {
        if front_ns_per_m == rear_ns_per_m {
            return Self::skyhook(front_ns_per_m, damper);
        }
        let damper = MrDamper::new(*damper);
        Candidate {
            name: format!("skyhook {front_ns_per_m:.0}/{rear_ns_per_m:.0} N·s/m"),
            controllers: Corner::ALL.map(|c| Controller::Skyhook {
                sky_damping_ns_per_m: match c.axle() {
                    Axle::Front => front_ns_per_m,
                    Axle::Rear => rear_ns_per_m,
                },
                damper,
            }),
        }
    }

    /// Semi-active skyhook at every corner on the body velocity above it,
    /// sky damping `sky_damping_ns_per_m`: `skyhook 2000 N·s/m`.
    pub fn skyhook(sky_damping_ns_per_m: f64, damper: &MrDamperParams) -> Self {
        Candidate {
            name: format!("skyhook {sky_damping_ns_per_m:.0} N·s/m"),
            controllers: [Controller::Skyhook {
                sky_damping_ns_per_m,
                damper: MrDamper::new(*damper),
            }; 4],
        }
    }
}

/// The figures of one controller on one road (an ISO road: the means over
/// its seeds).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Score {
    /// RMS heave acceleration at the CG, m/s².
    pub rms_heave_accel: f64,
    /// ISO 2631-1 Wk-weighted RMS heave acceleration, m/s².
    pub wk_rms_heave_accel: f64,
    /// RMS pitch acceleration, rad/s².
    pub rms_pitch_accel: f64,
    /// RMS roll acceleration, rad/s².
    pub rms_roll_accel: f64,
    /// max |deflection| over the four corners, m.
    pub max_stroke_m: f64,
    /// max |NDTL| over the four corners.
    pub max_ndtl: f64,
    /// Mean MR coil power of the four dampers, W.
    pub coil_power_w: f64,
}

impl From<FullCarMetrics> for Score {
    fn from(m: FullCarMetrics) -> Self {
        let s = FullCarSummary::from(m);
        Score {
            rms_heave_accel: s.rms_heave_accel,
            wk_rms_heave_accel: s.wk_rms_heave_accel,
            rms_pitch_accel: s.rms_pitch_accel,
            rms_roll_accel: s.rms_roll_accel,
            max_stroke_m: s.max_deflection,
            max_ndtl: s.max_ndtl,
            coil_power_w: s.coil_power_w,
        }
    }
}

impl Score {
    /// The mean of each figure over `scores` (zero for none).
    pub fn mean(scores: &[Score]) -> Score {
        let n = scores.len().max(1) as f64;
        let sum = |f: fn(&Score) -> f64| scores.iter().map(f).sum::<f64>() / n;
        Score {
            rms_heave_accel: sum(|s| s.rms_heave_accel),
            wk_rms_heave_accel: sum(|s| s.wk_rms_heave_accel),
            rms_pitch_accel: sum(|s| s.rms_pitch_accel),
            rms_roll_accel: sum(|s| s.rms_roll_accel),
            max_stroke_m: sum(|s| s.max_stroke_m),
            max_ndtl: sum(|s| s.max_ndtl),
            coil_power_w: sum(|s| s.coil_power_w),
        }
    }

    /// The figure on the second axis of a road.
    pub fn second(&self, axis: SecondAxis) -> f64 {
        match axis {
            SecondAxis::MaxStroke => self.max_stroke_m,
            SecondAxis::MaxNdtl => self.max_ndtl,
        }
    }

    /// Each figure over `reference`'s (see [`ratio`]).
    pub fn ratios_to(&self, reference: &Score) -> Ratios {
        Ratios {
            rms_heave_accel: ratio(self.rms_heave_accel, reference.rms_heave_accel),
            wk_rms_heave_accel: ratio(self.wk_rms_heave_accel, reference.wk_rms_heave_accel),
            rms_pitch_accel: ratio(self.rms_pitch_accel, reference.rms_pitch_accel),
            rms_roll_accel: ratio(self.rms_roll_accel, reference.rms_roll_accel),
            max_stroke_m: ratio(self.max_stroke_m, reference.max_stroke_m),
            max_ndtl: ratio(self.max_ndtl, reference.max_ndtl),
        }
    }
}

/// `value / reference`; 1 when both are zero (roll on a symmetric road),
/// infinite when only the reference is (in JSON: null).
pub fn ratio(value: f64, reference: f64) -> f64 {
    if reference == 0.0 {
        if value == 0.0 {
            1.0
        } else {
            f64::INFINITY
        }
    } else {
        value / reference
    }
}

/// A [`Score`] over the 0 A damper's on the same road.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Ratios {
    /// RMS heave.
    pub rms_heave_accel: f64,
    /// Wk-weighted heave.
    pub wk_rms_heave_accel: f64,
    /// RMS pitch.
    pub rms_pitch_accel: f64,
    /// RMS roll.
    pub rms_roll_accel: f64,
    /// Max stroke.
    pub max_stroke_m: f64,
    /// Max NDTL.
    pub max_ndtl: f64,
}

impl Ratios {
    /// The four comfort ratios of verdict (a), by field name.
    pub fn comfort(&self) -> [(&'static str, f64); 4] {
        [
            ("rms_heave_accel", self.rms_heave_accel),
            ("wk_rms_heave_accel", self.wk_rms_heave_accel),
            ("rms_pitch_accel", self.rms_pitch_accel),
            ("rms_roll_accel", self.rms_roll_accel),
        ]
    }
}

/// One controller on one road.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RoadScore {
    /// The road's name ([`RoadCase::name`]).
    pub road: String,
    /// The figures (an ISO road: means over the seeds).
    pub score: Score,
    /// `score` over the 0 A damper's.
    pub ratios: Ratios,
    /// Per realisation (the seeds of an ISO road, in order).
    pub per_seed: Vec<SeedScore>,
}

/// One realisation's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeedScore {
    /// The ISO 8608 seed (null for an obstacle).
    pub seed: Option<u64>,
    /// Its figures.
    pub score: Score,
    /// Over the 0 A damper's on the same realisation.
    pub ratios: Ratios,
}

/// Verdict (a): every comfort ratio (heave, Wk heave, pitch, roll) at most
/// 1.000 on every road.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NeverWorse {
    /// Whether it holds.
    pub holds: bool,
    /// The largest comfort ratio over the roads (ISO: of the seed means).
    pub worst_ratio: f64,
    /// Which ratio it is (a field of [`Ratios`]).
    pub worst_metric: &'static str,
    /// On which road.
    pub worst_road: String,
    /// The largest comfort ratio of any single realisation, for an ISO road
    /// on one seed (not part of the verdict: the seed means are).
    pub worst_single_ratio: f64,
    /// Which ratio.
    pub worst_single_metric: &'static str,
    /// On which road.
    pub worst_single_road: String,
    /// On which seed (null for an obstacle).
    pub worst_single_seed: Option<u64>,
}

/// Verdict (b) on one road.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrontCheck {
    /// The road.
    pub road: String,
    /// The axis beside Wk heave.
    pub second_axis: SecondAxis,
    /// The fixed currents that do at least as well on both axes, A.
    pub dominated_by_a: Vec<f64>,
    /// Of those, the one with the lowest Wk heave (null when none).
    pub dominating_a: Option<f64>,
}

/// Verdict (b): on no road does a fixed current do at least as well on Wk
/// heave and the road's second axis (max stroke on the bumps and the
/// pothole, max NDTL on the ISO roads).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BeyondFront {
    /// Whether it holds.
    pub holds: bool,
    /// Roads on which a fixed current dominates.
    pub dominated_roads: usize,
    /// Per road.
    pub roads: Vec<FrontCheck>,
}

/// A scored controller's row of the scorecard.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CandidateScore {
    /// Its name.
    pub name: String,
    /// Per road, in the matrix's order.
    pub roads: Vec<RoadScore>,
    /// Verdict (a).
    pub never_worse: NeverWorse,
    /// Verdict (b).
    pub beyond_front: BeyondFront,
}

/// One fixed current's row.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FixedScore {
    /// The current, A.
    pub current_a: f64,
    /// Per road, in the matrix's order.
    pub roads: Vec<RoadScore>,
}

/// A road as the scorecard lists it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RoadInfo {
    /// Its name.
    pub name: String,
    /// Speed, km/h.
    pub speed_kmh: f64,
    /// The axis beside Wk heave in verdict (b).
    pub second_axis: SecondAxis,
    /// The ISO seeds (empty for an obstacle).
    pub seeds: Vec<u64>,
    /// Simulated time per realisation, s.
    pub duration_s: f64,
}

/// The whole scorecard.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scorecard {
    /// Control period, s.
    pub td_s: f64,
    /// Periods between a measurement and its command acting.
    pub actuation_delay_steps: usize,
    /// RK4 sub-steps per period.
    pub substeps: usize,
    /// The roads, in order.
    pub roads: Vec<RoadInfo>,
    /// The fixed-setting front, by current.
    pub fixed: Vec<FixedScore>,
    /// The scored controllers, in the order given.
    pub candidates: Vec<CandidateScore>,
}

impl Scorecard {
    /// The fixed current's row (`current_a` as given to [`Options`]).
    pub fn fixed_at(&self, current_a: f64) -> Option<&FixedScore> {
        self.fixed.iter().find(|f| f.current_a == current_a)
    }

    /// A scored controller's row by name.
    pub fn candidate(&self, name: &str) -> Option<&CandidateScore> {
        self.candidates.iter().find(|c| c.name == name)
    }
}

/// How the runs are made.
#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    /// Control period, s ([`TD_S`]).
    pub td_s: f64,
    /// The full-car loop's options: one period of delay as over CAN, 4 RK4
    /// sub-steps, no quantisation, no coil lag.
    pub sim: FullCarSimOptions,
    /// The front's currents, A ([`fixed_currents_a`]); must hold 0 A, the
    /// reference of every ratio.
    pub fixed_currents_a: Vec<f64>,
    /// Threads the roads are spread over (at least 1).
    pub threads: usize,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            td_s: TD_S,
            sim: FullCarSimOptions {
                actuation_delay_steps: 1,
                keep_trace: false,
                ..FullCarSimOptions::default()
            },
            fixed_currents_a: fixed_currents_a(),
            threads: 1,
        }
    }
}

/// Why the scorecard cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvaluateError {
    /// The front has no 0 A setting to take the ratios to.
    #[error("the fixed currents must include 0 A, the reference of the ratios")]
    NoReference,
    /// No roads.
    #[error("no roads to evaluate on")]
    NoRoads,
    /// A road without realisations.
    #[error("road {0} has no realisation")]
    EmptyRoad(String),
}

/// The figures of each controller (`controllers[j]`) on every realisation of
/// every road: `[road][realisation][controller]`. Realisations are spread
/// over `threads` threads; each run is deterministic, so the result does
/// not depend on the thread count.
pub fn run_matrix(
    params: &FullCarParams,
    damper: &MrDamperParams,
    roads: &[RoadCase],
    controllers: &[[Controller; 4]],
    options: &Options,
) -> Vec<Vec<Vec<Score>>> {
    let jobs: Vec<(usize, usize)> = roads
        .iter()
        .enumerate()
        .flat_map(|(r, road)| (0..road.realisations.len()).map(move |k| (r, k)))
        .collect();
    let run = |&(r, k): &(usize, usize)| -> Vec<Score> {
        let real = &roads[r].realisations[k];
        controllers
            .iter()
            .map(|c| {
                simulate_full_car(
                    params,
                    damper,
                    &real.tracks,
                    c,
                    options.td_s,
                    real.duration_s,
                    &options.sim,
                )
                .metrics
                .into()
            })
            .collect()
    };
    let threads = options.threads.clamp(1, jobs.len().max(1));
    let results: Vec<Vec<Score>> = if threads == 1 {
        jobs.iter().map(run).collect()
    } else {
        let next = AtomicUsize::new(0);
        let slots: Mutex<Vec<Option<Vec<Score>>>> = Mutex::new(vec![None; jobs.len()]);
        std::thread::scope(|scope| {
            for _ in 0..threads {
                scope.spawn(|| loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(job) = jobs.get(i) else { break };
                    let scores = run(job);
                    slots.lock().expect("no worker panics holding the lock")[i] = Some(scores);
                });
            }
        });
        slots
            .into_inner()
            .expect("workers done")
            .into_iter()
            .map(|s| s.expect("every job ran"))
            .collect()
    };
    let mut out: Vec<Vec<Vec<Score>>> = roads
        .iter()
        .map(|road| Vec::with_capacity(road.realisations.len()))
        .collect();
    for ((r, _), scores) in jobs.iter().zip(results) {
        out[*r].push(scores);
    }
    out
}

/// The scorecard: the front (`options.fixed_currents_a`) and `candidates`
/// on `roads`, with the ratios to 0 A and both verdicts for each candidate.
pub fn evaluate(
    params: &FullCarParams,
    damper: &MrDamperParams,
    roads: &[RoadCase],
    candidates: &[Candidate],
    options: &Options,
) -> Result<Scorecard, EvaluateError> {
    let reference = options
        .fixed_currents_a
        .iter()
        .position(|&i| i == 0.0)
        .ok_or(EvaluateError::NoReference)?;
    if roads.is_empty() {
        return Err(EvaluateError::NoRoads);
    }
    if let Some(road) = roads.iter().find(|r| r.realisations.is_empty()) {
        return Err(EvaluateError::EmptyRoad(road.name.clone()));
    }
    let mut controllers: Vec<[Controller; 4]> = options
        .fixed_currents_a
        .iter()
        .map(|&i| Candidate::passive(i).controllers)
        .collect();
    controllers.extend(candidates.iter().map(|c| c.controllers));
    let raw = run_matrix(params, damper, roads, &controllers, options);
    let rows: Vec<Vec<RoadScore>> = (0..controllers.len())
        .map(|j| {
            roads
                .iter()
                .zip(&raw)
                .map(|(road, runs)| road_score(road, runs, j, reference))
                .collect()
        })
        .collect();
    let nf = options.fixed_currents_a.len();
    let fixed: Vec<FixedScore> = options
        .fixed_currents_a
        .iter()
        .zip(&rows)
        .map(|(&current_a, roads)| FixedScore {
            current_a,
            roads: roads.clone(),
        })
        .collect();
    let candidates = candidates
        .iter()
        .zip(&rows[nf..])
        .map(|(c, scores)| CandidateScore {
            name: c.name.clone(),
            never_worse: never_worse(scores),
            beyond_front: beyond_front(roads, scores, &fixed),
            roads: scores.clone(),
        })
        .collect();
    Ok(Scorecard {
        td_s: options.td_s,
        actuation_delay_steps: options.sim.actuation_delay_steps,
        substeps: options.sim.substeps,
        roads: roads
            .iter()
            .map(|r| RoadInfo {
                name: r.name.clone(),
                speed_kmh: r.speed_kmh,
                second_axis: r.second_axis,
                seeds: r.realisations.iter().filter_map(|x| x.seed).collect(),
                duration_s: r.realisations[0].duration_s,
            })
            .collect(),
        fixed,
        candidates,
    })
}

/// Controller `j`'s row on one road from the road's runs
/// (`runs[realisation][controller]`), its ratios to controller `reference`:
/// an ISO road's figures are the means over its seeds.
pub fn road_score(road: &RoadCase, runs: &[Vec<Score>], j: usize, reference: usize) -> RoadScore {
    let per_seed: Vec<SeedScore> = road
        .realisations
        .iter()
        .zip(runs)
        .map(|(real, scores)| SeedScore {
            seed: real.seed,
            score: scores[j],
            ratios: scores[j].ratios_to(&scores[reference]),
        })
        .collect();
    let score = Score::mean(&per_seed.iter().map(|s| s.score).collect::<Vec<_>>());
    let reference = Score::mean(&runs.iter().map(|s| s[reference]).collect::<Vec<_>>());
    RoadScore {
        road: road.name.clone(),
        score,
        ratios: score.ratios_to(&reference),
        per_seed,
    }
}

/// Verdict (a) on a controller's rows.
pub fn never_worse(scores: &[RoadScore]) -> NeverWorse {
    let mut worst = (f64::NEG_INFINITY, "", String::new());
    let mut single = (f64::NEG_INFINITY, "", String::new(), None);
    for road in scores {
        for (metric, r) in road.ratios.comfort() {
            if r > worst.0 {
                worst = (r, metric, road.road.clone());
            }
        }
        for seed in &road.per_seed {
            for (metric, r) in seed.ratios.comfort() {
                if r > single.0 {
                    single = (r, metric, road.road.clone(), seed.seed);
                }
            }
        }
    }
    NeverWorse {
        holds: worst.0 <= 1.0,
        worst_ratio: worst.0,
        worst_metric: worst.1,
        worst_road: worst.2,
        worst_single_ratio: single.0,
        worst_single_metric: single.1,
        worst_single_road: single.2,
        worst_single_seed: single.3,
    }
}

/// Verdict (b) on a controller's rows against the front's.
pub fn beyond_front(roads: &[RoadCase], scores: &[RoadScore], fixed: &[FixedScore]) -> BeyondFront {
    let checks: Vec<FrontCheck> = roads
        .iter()
        .enumerate()
        .map(|(r, road)| {
            let axis = road.second_axis;
            let me = &scores[r].score;
            let dominating: Vec<(f64, Score)> = fixed
                .iter()
                .map(|f| (f.current_a, f.roads[r].score))
                .filter(|(_, s)| {
                    s.wk_rms_heave_accel <= me.wk_rms_heave_accel
                        && s.second(axis) <= me.second(axis)
                })
                .collect();
            let best = dominating
                .iter()
                .min_by(|a, b| a.1.wk_rms_heave_accel.total_cmp(&b.1.wk_rms_heave_accel))
                .map(|(i, _)| *i);
            FrontCheck {
                road: road.name.clone(),
                second_axis: axis,
                dominated_by_a: dominating.iter().map(|(i, _)| *i).collect(),
                dominating_a: best,
            }
        })
        .collect();
    let dominated = checks.iter().filter(|c| c.dominating_a.is_some()).count();
    BeyondFront {
        holds: dominated == 0,
        dominated_roads: dominated,
        roads: checks,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::vehicle::Vehicle;

    fn quick() -> (FullCarParams, MrDamperParams, Vec<RoadCase>) {
        let p = FullCarParams::jazar();
        let roads = road_matrix(&p, Matrix::Quick, &DESIGN_SEEDS).unwrap();
        (p, Vehicle::paper().damper, roads)
    }

    #[test]
    fn the_full_matrix_has_its_roads() {
        let p = FullCarParams::jazar();
        let roads = road_matrix(&p, Matrix::Full, &DESIGN_SEEDS).unwrap();
        let names: Vec<&str> = roads.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(roads.len(), 18, "{names:?}");
        for n in [
            "bump both 30 km/h",
            "bump left 30 km/h",
            "bump right 30 km/h",
            "pothole left 30 km/h",
            "bump left 20 km/h",
            "pothole left 50 km/h",
            "ISO B 40 km/h",
            "ISO C 90 km/h",
        ] {
            assert!(names.contains(&n), "{n} in {names:?}");
        }
        let iso = roads.iter().find(|r| r.name == "ISO C 60 km/h").unwrap();
        let seeds: Vec<_> = iso.realisations.iter().map(|r| r.seed).collect();
        assert_eq!(seeds, [1, 2, 3, 4, 5].map(Some));
        assert_eq!(iso.second_axis, SecondAxis::MaxNdtl);
        let held = road_matrix(&p, Matrix::Full, &HELD_OUT_SEEDS).unwrap();
        let iso = held.iter().find(|r| r.name == "ISO B 90 km/h").unwrap();
        assert_eq!(iso.realisations.len(), 3);
        assert_eq!(iso.realisations[0].seed, Some(6));
        assert!(road_matrix(&p, Matrix::Quick, &[]).is_err());
    }

    #[test]
    fn a_controller_equal_to_the_soft_damper_is_ratio_one_and_dominated_by_it() {
        let (p, damper, roads) = quick();
        let same = Candidate {
            name: "soft".into(),
            controllers: [Controller::Passive { current_a: 0.0 }; 4],
        };
        let options = Options {
            fixed_currents_a: vec![0.0, 0.5, 1.0],
            ..Options::default()
        };
        let card = evaluate(&p, &damper, &roads, &[same], &options).unwrap();
        let c = card.candidate("soft").unwrap();
        for road in &c.roads {
            for (_, r) in road.ratios.comfort() {
                assert_eq!(r, 1.0, "{}", road.road);
            }
        }
        assert!(c.never_worse.holds);
        assert_eq!(c.never_worse.worst_ratio, 1.0);
        assert_eq!(c.never_worse.worst_single_ratio, 1.0);
        assert!(!c.beyond_front.holds);
        assert_eq!(c.beyond_front.dominated_roads, roads.len());
        for check in &c.beyond_front.roads {
            assert!(check.dominated_by_a.contains(&0.0), "{check:?}");
        }
        // A stiffer fixed setting is the same run as the front's.
        assert_eq!(
            card.fixed_at(0.5).unwrap().roads[0].score.coil_power_w,
            4.0 * 0.25 * p.coil_resistance_ohm
        );
    }

    #[test]
    fn verdict_a_names_the_worst_ratio_and_b_the_dominating_current() {
        let s = |wk: f64, stroke: f64| Score {
            rms_heave_accel: 1.0,
            wk_rms_heave_accel: wk,
            rms_pitch_accel: 1.0,
            rms_roll_accel: 0.0,
            max_stroke_m: stroke,
            max_ndtl: 0.5,
            coil_power_w: 0.0,
        };
        let reference = s(1.0, 0.05);
        let road = |name: &str, score: Score| RoadScore {
            road: name.into(),
            score,
            ratios: score.ratios_to(&reference),
            per_seed: vec![SeedScore {
                seed: None,
                score,
                ratios: score.ratios_to(&reference),
            }],
        };
        let rows = vec![road("a", s(0.9, 0.06)), road("b", s(1.02, 0.04))];
        let v = never_worse(&rows);
        assert!(!v.holds);
        assert_eq!(v.worst_metric, "wk_rms_heave_accel");
        assert_eq!(v.worst_road, "b");
        assert!((v.worst_ratio - 1.02).abs() < 1e-12);
        // Roll 0 on both: ratio 1, not NaN.
        assert_eq!(rows[0].ratios.rms_roll_accel, 1.0);
        let (p, _, _) = quick();
        let roads: Vec<RoadCase> = road_matrix(&p, Matrix::Quick, &[1]).unwrap()[..2].to_vec();
        let fixed = vec![
            FixedScore {
                current_a: 0.0,
                roads: vec![road("a", reference), road("b", reference)],
            },
            FixedScore {
                current_a: 0.4,
                roads: vec![road("a", s(0.85, 0.055)), road("b", s(0.8, 0.03))],
            },
            FixedScore {
                current_a: 0.6,
                roads: vec![road("a", s(0.8, 0.07)), road("b", s(0.9, 0.035))],
            },
        ];
        let b = beyond_front(&roads, &rows, &fixed);
        assert!(!b.holds);
        assert_eq!(b.dominated_roads, 2);
        assert_eq!(b.roads[0].dominated_by_a, vec![0.4]);
        assert_eq!(b.roads[1].dominated_by_a, vec![0.4, 0.6]);
        assert_eq!(b.roads[1].dominating_a, Some(0.4));
        let better = vec![road("a", s(0.8, 0.05)), road("b", s(0.7, 0.04))];
        assert!(beyond_front(&roads, &better, &fixed).holds);
    }

    #[test]
    fn threads_do_not_change_the_figures() {
        let (p, damper, roads) = quick();
        let controllers = [
            Candidate::paper_k(&damper).controllers,
            Candidate::skyhook(2000.0, &damper).controllers,
        ];
        let one = run_matrix(&p, &damper, &roads, &controllers, &Options::default());
        let two = run_matrix(
            &p,
            &damper,
            &roads,
            &controllers,
            &Options {
                threads: 2,
                ..Options::default()
            },
        );
        assert_eq!(one, two);
        // Skyhook drives current from the body velocity it is given.
        assert!(one[0][0][1].coil_power_w > 0.0);
    }
}
