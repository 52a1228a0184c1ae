//! How a pair of per-axle gains rides the full car, judged as the
//! scorecard ([`crate::offline::evaluate`]) judges any controller: on its
//! road matrix, against the damper at every fixed current. The fixed
//! currents' runs are made once ([`Bench::new`]) and reused for every gain
//! a weight search tries, so a candidate costs only its own runs.

use crate::core::control::{Controller, OutputFeedbackGain};
use crate::model::damper::MrDamper;
use crate::model::full_car::{Axle, Corner, FullCarParams};
use crate::model::vehicle::Vehicle;
use crate::offline::evaluate::{
    beyond_front, never_worse, road_matrix, road_score, run_matrix, BeyondFront, FixedScore,
    Matrix, NeverWorse, Options, RoadCase, RoadScore, Score,
};
use crate::sim::road::RoadError;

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

/// A road matrix with its fixed-current runs.
#[derive(Debug, Clone)]
pub struct Bench {
    /// The full car.
    pub params: FullCarParams,
    /// The roads.
    pub roads: Vec<RoadCase>,
    /// The fixed currents' rows, [`Options::fixed_currents_a`] order.
    pub fixed: Vec<FixedScore>,
    /// Runs of the fixed currents, `[road][realisation][current]`.
    raw_fixed: Vec<Vec<Vec<Score>>>,
    /// Index of 0 A in the currents.
    reference: usize,
    /// How the runs are made.
    pub options: Options,
}

/// How a gain pair did on a bench: the scorecard's two verdicts.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BenchScore {
    /// Rows per road (ratios to 0 A).
    pub roads: Vec<RoadScore>,
    /// Verdict (a): never worse than 0 A on heave, Wk heave, pitch, roll.
    pub never_worse: NeverWorse,
    /// Verdict (b): no fixed current as good on both axes of a road.
    pub beyond_front: BeyondFront,
}

impl BenchScore {
    /// Mean Wk heave ratio over the roads.
    pub fn mean_wk_ratio(&self) -> f64 {
        self.roads
            .iter()
            .map(|r| r.ratios.wk_rms_heave_accel)
            .sum::<f64>()
            / self.roads.len().max(1) as f64
    }
}

impl Bench {
    /// The scorecard's `matrix` on ISO `seeds` for `vehicle`'s full car,
    /// with the fixed currents of `options` run on it.
    pub fn new(
        vehicle: &Vehicle,
        matrix: Matrix,
        seeds: &[u64],
        options: Options,
    ) -> Result<Self, RoadError> {
        let params = FullCarParams::from_vehicle(vehicle);
        let roads = road_matrix(&params, matrix, seeds)?;
        let reference = options
            .fixed_currents_a
            .iter()
            .position(|&i| i == 0.0)
            .ok_or_else(|| RoadError::Invalid("the fixed currents must include 0 A".into()))?;
        let controllers: Vec<[Controller; 4]> = options
            .fixed_currents_a
            .iter()
            .map(|&i| [Controller::Passive { current_a: i }; 4])
            .collect();
        let raw_fixed = run_matrix(&params, &vehicle.damper, &roads, &controllers, &options);
        let fixed = options
            .fixed_currents_a
            .iter()
            .enumerate()
            .map(|(j, &current_a)| FixedScore {
                current_a,
                roads: roads
                    .iter()
                    .zip(&raw_fixed)
                    .map(|(road, runs)| road_score(road, runs, j, reference))
                    .collect(),
            })
            .collect();
        Ok(Bench {
            params,
            roads,
            fixed,
            raw_fixed,
            reference,
            options,
        })
    }

    /// The verdicts of a front and a rear gain on the bench.
    pub fn score(
        &self,
        vehicle: &Vehicle,
        front: OutputFeedbackGain,
        rear: OutputFeedbackGain,
    ) -> BenchScore {
        let controllers = [axle_controllers(vehicle, front, rear)];
        let raw = run_matrix(
            &self.params,
            &vehicle.damper,
            &self.roads,
            &controllers,
            &self.options,
        );
        let nf = self.options.fixed_currents_a.len();
        let roads: Vec<RoadScore> = self
            .roads
            .iter()
            .zip(raw.iter().zip(&self.raw_fixed))
            .map(|(road, (mine, fixed))| {
                // The candidate's runs after the fixed currents', as
                // `evaluate` lays them out.
                let runs: Vec<Vec<Score>> = fixed
                    .iter()
                    .zip(mine)
                    .map(|(f, m)| f.iter().chain(m.iter()).copied().collect())
                    .collect();
                road_score(road, &runs, nf, self.reference)
            })
            .collect();
        BenchScore {
            never_worse: never_worse(&roads),
            beyond_front: beyond_front(&self.roads, &roads, &self.fixed),
            roads,
        }
    }
}

/// Text table of a bench score, one road a line: the four comfort ratios,
/// the second axis's ratio and the fixed currents as good on both.
pub fn table(score: &BenchScore) -> String {
    let mut out = String::from(
        "road                     heave   Wk      pitch   roll    | 2nd axis ratio   fixed current as good on Wk heave and 2nd axis\n",
    );
    for (road, check) in score.roads.iter().zip(&score.beyond_front.roads) {
        let r = |x: f64| {
            if x.is_finite() {
                format!("{x:.4}")
            } else {
                "  -   ".to_string()
            }
        };
        let q = &road.ratios;
        let (axis, second) = if check.second_axis == crate::offline::evaluate::SecondAxis::MaxStroke
        {
            ("stroke", q.max_stroke_m)
        } else {
            ("NDTL  ", q.max_ndtl)
        };
        out.push_str(&format!(
            "{:24} {}  {}  {}  {}  | {axis} {}    {}\n",
            road.road,
            r(q.rms_heave_accel),
            r(q.wk_rms_heave_accel),
            r(q.rms_pitch_accel),
            r(q.rms_roll_accel),
            r(second),
            if check.dominated_by_a.is_empty() {
                "none".to_string()
            } else {
                let list: Vec<String> = check
                    .dominated_by_a
                    .iter()
                    .map(|i| format!("{i:.1}"))
                    .collect();
                format!("{} A", list.join(", "))
            }
        ));
    }
    out
}
