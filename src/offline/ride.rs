//! How a per-axle gain rides the seven-degree-of-freedom full car, next to
//! the passive damper: a small set of roads built by
//! [`crate::sim::scenario::Scenario::build_full_car`] (the tools' own road
//! builder), run with [`simulate_full_car`] as `damper-lab sim --full-car`
//! runs them (one control period of actuation delay), and the ratios to
//! 0 A passive of heave, Wk heave, pitch and roll acceleration. On the
//! obstacle roads (bump, pothole) the gain is also set against every fixed
//! current of the damper's range on Wk heave and max stroke; on the random
//! roads on Wk heave and max NDTL: a gain that some fixed current matches or
//! beats on both is no better than a knob.

use crate::core::control::{Controller, OutputFeedbackGain};
use crate::model::damper::MrDamper;
use crate::model::full_car::{Axle, Corner, FullCarParams};
use crate::model::vehicle::Vehicle;
use crate::sim::full_car::{simulate_full_car, FullCarMetrics, FullCarSimOptions, RoadTracks, Side};
use crate::sim::scenario::{FullCarRoad, Scenario, ScenarioKind};

/// One road of the set.
#[derive(Debug, Clone, PartialEq)]
pub struct RideRoad {
    /// Name as the summaries print it, e.g. `bump both 30 km/h`.
    pub name: String,
    /// Bump or pothole (true), or a random road (false).
    pub obstacle: bool,
    /// The two tracks.
    pub tracks: RoadTracks,
    /// Simulated time, s.
    pub duration_s: f64,
}

/// What a road set is made of: obstacles `(pothole, side, speed km/h)` and
/// random roads `(ISO class, speed km/h, seed)`.
#[derive(Debug, Clone, PartialEq)]
pub struct RoadSet {
    /// `(pothole, side, speed)`.
    pub obstacles: Vec<(bool, Side, f64)>,
    /// `(class, speed, seed)`.
    pub random: Vec<(&'static str, f64, u64)>,
}

impl RoadSet {
    /// The roads the weights are tuned on: the bump on both tracks and on
    /// one, the pothole on one, at 30 and 50 km/h, and ISO 8608 classes
    /// B–D at 40–80 km/h (seeds 1–3).
    pub fn tuning() -> Self {
        RoadSet {
            obstacles: vec![
                (false, Side::Both, 30.0),
                (false, Side::Left, 30.0),
                (true, Side::Left, 30.0),
                (true, Side::Both, 50.0),
            ],
            random: vec![("C", 60.0, 1), ("B", 80.0, 2), ("D", 40.0, 3)],
        }
    }

    /// Roads the weights never saw: other speeds, sides and seeds.
    pub fn held_out() -> Self {
        RoadSet {
            obstacles: vec![
                (false, Side::Right, 20.0),
                (false, Side::Both, 50.0),
                (true, Side::Right, 40.0),
                (true, Side::Both, 20.0),
            ],
            random: vec![
                ("C", 60.0, 11),
                ("A", 100.0, 12),
                ("C", 40.0, 13),
                ("D", 60.0, 14),
            ],
        }
    }

    /// The tracks of every road, for `params`.
    pub fn build(&self, params: &FullCarParams) -> Vec<RideRoad> {
        let mut out = Vec::new();
        for &(pothole, side, speed) in &self.obstacles {
            let scenario = Scenario {
                scenario: ScenarioKind::Bump,
                class: "A".into(),
                speed_kmh: Some(speed),
                duration: None,
                seed: 1,
                road_csv: None,
            };
            let built = scenario
                .build_full_car(params, FullCarRoad { side, pothole })
                .expect("the set's roads are in range");
            out.push(RideRoad {
                name: format!("{} {} {speed} km/h", built.road, side.name()),
                obstacle: true,
                tracks: built.tracks,
                duration_s: built.duration_s,
            });
        }
        for &(class, speed, seed) in &self.random {
            let scenario = Scenario {
                scenario: ScenarioKind::Iso8608,
                class: class.into(),
                speed_kmh: Some(speed),
                duration: None,
                seed,
                road_csv: None,
            };
            let built = scenario
                .build_full_car(
                    params,
                    FullCarRoad {
                        side: Side::Both,
                        pothole: false,
                    },
                )
                .expect("the set's roads are in range");
            out.push(RideRoad {
                name: format!("ISO {class} {speed} km/h seed {seed}"),
                obstacle: false,
                tracks: built.tracks,
                duration_s: built.duration_s,
            });
        }
        out
    }
}

/// The controllers of the four corners for a front and a rear gain.
pub fn axle_controllers(
    vehicle: &Vehicle,
    front: OutputFeedbackGain,
    rear: OutputFeedbackGain,
) -> [Controller; 4] {
    let damper = MrDamper::new(vehicle.damper);
    Corner::ALL.map(|c| Controller::SemiActive {
        gain: match c.axle() {
            Axle::Front => front,
            Axle::Rear => rear,
        },
        damper,
    })
}

/// One run of the full car at `td_s` with the tools' default options.
pub fn ride(
    vehicle: &Vehicle,
    road: &RideRoad,
    controllers: &[Controller; 4],
    td_s: f64,
) -> FullCarMetrics {
    let params = FullCarParams::from_vehicle(vehicle);
    simulate_full_car(
        &params,
        &vehicle.damper,
        &road.tracks,
        controllers,
        td_s,
        road.duration_s,
        &FullCarSimOptions::default(),
    )
    .metrics
}

/// The four comfort figures of a run: RMS heave, Wk heave, pitch and roll
/// acceleration.
pub fn comfort(m: &FullCarMetrics) -> [f64; 4] {
    [
        m.rms_heave_accel,
        m.wk_rms_heave_accel,
        m.rms_pitch_accel,
        m.rms_roll_accel,
    ]
}

/// Names of [`comfort`]'s entries.
pub const COMFORT_NAMES: [&str; 4] = ["heave", "wk_heave", "pitch", "roll"];

/// The second figure the fixed currents are set against: max stroke on an
/// obstacle, max NDTL on a random road.
pub fn safety(m: &FullCarMetrics, obstacle: bool) -> f64 {
    let worst = |x: &[f64; 4]| x.iter().copied().fold(0.0, f64::max);
    if obstacle {
        worst(&m.max_deflection)
    } else {
        worst(&m.max_ndtl)
    }
}

/// A passive (fixed-current) run's figures on one road, as the gain is
/// judged against them.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FixedCurrent {
    /// The current, A.
    pub current_a: f64,
    /// Its comfort figures ([`comfort`]).
    pub comfort: [f64; 4],
    /// Its safety figure ([`safety`]).
    pub safety: f64,
}

/// The fixed currents of one road: 0 A first, then `currents`.
pub fn fixed_currents(
    vehicle: &Vehicle,
    road: &RideRoad,
    currents: &[f64],
    td_s: f64,
) -> Vec<FixedCurrent> {
    currents
        .iter()
        .map(|&i| {
            let m = ride(
                vehicle,
                road,
                &[Controller::Passive { current_a: i }; 4],
                td_s,
            );
            FixedCurrent {
                current_a: i,
                comfort: comfort(&m),
                safety: safety(&m, road.obstacle),
            }
        })
        .collect()
}

/// The damper's fixed currents the gain is set against: 0 … max in 0.1 A
/// steps (0–1.8 A: 19 currents).
pub fn current_grid(vehicle: &Vehicle) -> Vec<f64> {
    let max = vehicle.damper.max_current_a;
    let min = vehicle.damper.min_current_a;
    let steps = ((max - min) / 0.1).round() as usize;
    (0..=steps)
        .map(|k| ((min + 0.1 * k as f64).min(max) * 10.0).round() / 10.0)
        .collect()
}

/// How a gain pair rode one road.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RoadScore {
    /// The road.
    pub road: String,
    /// Obstacle (stroke is the second figure) or random road (NDTL).
    pub obstacle: bool,
    /// Ratios to 0 A passive: heave, Wk heave, pitch, roll (NaN where the
    /// passive figure is zero, as roll on a road both tracks share).
    pub ratio: [f64; 4],
    /// The gain's Wk heave, m/s².
    pub wk_heave: f64,
    /// The gain's safety figure (max stroke m, or max NDTL).
    pub safety: f64,
    /// Its ratio to 0 A passive.
    pub safety_ratio: f64,
    /// Fixed currents at least as good on both Wk heave and the safety
    /// figure, A (empty: no knob setting matches the gain).
    pub dominated_by: Vec<f64>,
}

impl RoadScore {
    /// Largest of the four comfort ratios (NaN ignored).
    pub fn worst_ratio(&self) -> f64 {
        self.ratio
            .iter()
            .copied()
            .filter(|r| r.is_finite())
            .fold(0.0, f64::max)
    }
}

/// Scores a gain pair on `roads`, given each road's fixed-current runs
/// (`fixed[r]`, 0 A first).
pub fn score(
    vehicle: &Vehicle,
    roads: &[RideRoad],
    fixed: &[Vec<FixedCurrent>],
    front: OutputFeedbackGain,
    rear: OutputFeedbackGain,
    td_s: f64,
) -> Vec<RoadScore> {
    let controllers = axle_controllers(vehicle, front, rear);
    roads
        .iter()
        .zip(fixed)
        .map(|(road, fixed)| {
            let m = ride(vehicle, road, &controllers, td_s);
            let c = comfort(&m);
            let s = safety(&m, road.obstacle);
            let passive = &fixed[0];
            let ratio = std::array::from_fn(|i| {
                if passive.comfort[i] > 1e-9 {
                    c[i] / passive.comfort[i]
                } else {
                    f64::NAN
                }
            });
            let dominated_by = fixed
                .iter()
                .filter(|f| f.comfort[1] <= c[1] && f.safety <= s)
                .map(|f| f.current_a)
                .collect();
            RoadScore {
                road: road.name.clone(),
                obstacle: road.obstacle,
                ratio,
                wk_heave: c[1],
                safety: s,
                safety_ratio: s / passive.safety,
                dominated_by,
            }
        })
        .collect()
}

/// A gain pair on the tuning and the held-out roads.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RideReport {
    /// On [`RoadSet::tuning`].
    pub tuning: Vec<RoadScore>,
    /// On [`RoadSet::held_out`].
    pub held_out: Vec<RoadScore>,
}

/// Summary figures of a set of road scores.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RideSummary {
    /// Largest ratio to 0 A passive of heave, Wk heave, pitch or roll.
    pub worst_ratio: f64,
    /// Mean Wk heave ratio.
    pub mean_wk_ratio: f64,
    /// Roads on which some fixed current is at least as good on both
    /// figures.
    pub dominated_roads: usize,
}

/// [`RideSummary`] of `scores`.
pub fn summarise(scores: &[RoadScore]) -> RideSummary {
    RideSummary {
        worst_ratio: scores
            .iter()
            .map(RoadScore::worst_ratio)
            .fold(0.0, f64::max),
        mean_wk_ratio: scores.iter().map(|s| s.ratio[1]).sum::<f64>() / scores.len().max(1) as f64,
        dominated_roads: scores.iter().filter(|s| !s.dominated_by.is_empty()).count(),
    }
}

/// Roads of a set with their fixed-current runs, made once and reused for
/// every gain judged on them.
#[derive(Debug, Clone)]
pub struct Bench {
    /// The roads.
    pub roads: Vec<RideRoad>,
    /// Each road's fixed-current runs, 0 A first.
    pub fixed: Vec<Vec<FixedCurrent>>,
}

impl Bench {
    /// Builds `set` for `vehicle`'s full car and runs the fixed currents of
    /// [`current_grid`] on it.
    pub fn new(vehicle: &Vehicle, set: &RoadSet, td_s: f64) -> Self {
        let roads = set.build(&FullCarParams::from_vehicle(vehicle));
        let grid = current_grid(vehicle);
        let fixed = roads
            .iter()
            .map(|r| fixed_currents(vehicle, r, &grid, td_s))
            .collect();
        Bench { roads, fixed }
    }

    /// Scores a gain pair on the bench.
    pub fn score(
        &self,
        vehicle: &Vehicle,
        front: OutputFeedbackGain,
        rear: OutputFeedbackGain,
        td_s: f64,
    ) -> Vec<RoadScore> {
        score(vehicle, &self.roads, &self.fixed, front, rear, td_s)
    }
}

/// Text table of road scores, one road a line.
pub fn table(scores: &[RoadScore]) -> String {
    let mut out = String::from(
        "road                           heave  Wk     pitch  roll   | stroke/NDTL  fixed current as good on both\n",
    );
    for s in scores {
        let r = |x: f64| {
            if x.is_finite() {
                format!("{x:.4}")
            } else {
                "  -   ".to_string()
            }
        };
        out.push_str(&format!(
            "{:30} {} {} {} {} | {} {}  {}\n",
            s.road,
            r(s.ratio[0]),
            r(s.ratio[1]),
            r(s.ratio[2]),
            r(s.ratio[3]),
            if s.obstacle { "stroke" } else { "NDTL  " },
            r(s.safety_ratio),
            if s.dominated_by.is_empty() {
                "none".to_string()
            } else {
                let list: Vec<String> =
                    s.dominated_by.iter().map(|i| format!("{i:.1}")).collect();
                format!("{} A", list.join(", "))
            }
        ));
    }
    out
}
