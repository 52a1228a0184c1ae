//! Theorem 1 solved: min γ² subject to LMI (14) with Clarabel's SDP solver,
//! then the answer checked by [`crate::offline::lmi::verify`], which does not trust
//! the solver.
//!
//! # Why the problem is transformed before it is solved
//! At Td = 1 ms, Ad = I + Td·A is within 1e-3 of the identity, Q is of order
//! 1e-8 and γ² of order 50: handed to an interior-point solver as it stands,
//! (14) stalls or returns a point that violates it. Two exact, invertible
//! changes make it well posed, and neither changes the feasible set:
//!
//! 1. The δ-operator congruence: block row/column 3 gets block row/column 1
//!    added to it, then is scaled by 1/√Td. Block (3,1) becomes
//!    √Td·(A·Q + B·F·Cy) and block (3,3) becomes He(A·Q + B·F·Cy): the
//!    continuous-time dynamics, with the identity that swamped them removed.
//! 2. Scaling: the variables are solved for in units where they are of
//!    order one (Q, F, G divided by Td in the first pass), and in a second
//!    pass the LMI is equilibrated by the diagonal congruence
//!    D = diag(1/√|Mᵢᵢ|) taken from the first pass's solution, with the
//!    variables rescaled to that solution's magnitudes.
//!
//! The second pass asks for the equilibrated matrix to be ⪯ −η·I (η = 1e-7
//! next to its unit diagonal), so the optimum sits strictly inside (14)
//! rather than on its boundary, where rounding would put it on either side;
//! the first pass only has to land near the optimum. Whatever the passes
//! return is verified in the original form (14), second pass first.

use crate::model::state_space::StateSpace;
use crate::model::vehicle::Vehicle;
use crate::offline::lmi::{lmi_matrix, verify, LmiVariables, Multipliers, Verification, LMI_SIZE};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::{DMatrix, Matrix1x2, Matrix2, Matrix4};
use std::time::Instant;

/// Number of decision variables: Q (10), F (2), G (4), γ² (1).
pub const VARIABLES: usize = 17;
const GAMMA_SQ: usize = 16;

/// Sample times the synthesis is tested for (the range).
pub const TD_RANGE_S: (f64, f64) = (0.5e-3, 10e-3);

/// Options of one synthesis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SynthOptions {
    /// Control period Td the discrete model is made for, s.
    pub td_s: f64,
    /// The multipliers ε1, ε2.
    pub eps: Multipliers,
}

impl Default for SynthOptions {
    fn default() -> Self {
        SynthOptions {
            td_s: 1e-3,
            eps: Multipliers::PAPER,
        }
    }
}

/// A solved and verified synthesis.
#[derive(Debug, Clone, PartialEq)]
pub struct Synthesis {
    /// The solution (Q, F, G, γ²).
    pub variables: LmiVariables,
    /// The independent check it passed.
    pub verification: Verification,
    /// Clarabel's status of the pass that gave the answer.
    pub solver_status: String,
    /// Clarabel's iterations in that pass.
    pub iterations: u32,
    /// Wall time of all passes, ms.
    pub solve_ms: f64,
}

/// Why a synthesis gave no gain. Every variant says which step failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SynthError {
    /// A vehicle (or vertex) fails the plausibility rules.
    #[error("invalid vehicle{vertex}: {section}.{key} {reason}")]
    InvalidVehicle {
        /// ` (vertex n)` when several vehicles are given, else empty.
        vertex: String,
        /// TOML section of the bad value.
        section: &'static str,
        /// Key of the bad value.
        key: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// An option (Td, ε, the vehicle list) is out of range.
    #[error("invalid option: {0}")]
    InvalidOption(String),
    /// The solver proved (14) infeasible.
    #[error("the solver found (14) infeasible ({status}): no K with this Td and ε1 = {eps1}, ε2 = {eps2} certifies the loop; try --search-eps, other ε, or fewer/closer vertices")]
    Infeasible {
        /// Clarabel's status.
        status: String,
        /// ε1 of the attempt.
        eps1: f64,
        /// ε2 of the attempt.
        eps2: f64,
    },
    /// The solver stopped with neither an answer nor a proof of infeasibility.
    #[error("the solver did not converge ({status}) on (14) for ε1 = {eps1}, ε2 = {eps2}: with these ε the LMI is infeasible or too close to it to solve (typical at long Td); try --search-eps or other ε")]
    NotConverged {
        /// Clarabel's status, or why the set-up failed.
        status: String,
        /// ε1 of the attempt.
        eps1: f64,
        /// ε2 of the attempt.
        eps2: f64,
    },
    /// The solver's point failed [`verify`].
    #[error("the solver returned a point that fails the independent check: {}", .verification.failures.join("; "))]
    CheckFailed {
        /// What the independent check found.
        verification: Box<Verification>,
    },
}

/// The discrete models, one per vertex, after validating each vehicle.
pub fn discrete_models(vehicles: &[Vehicle], td_s: f64) -> Result<Vec<StateSpace>, SynthError> {
    if !(td_s > 0.0 && td_s.is_finite()) {
        return Err(SynthError::InvalidOption(format!(
            "Td must be a finite number > 0 s, got {td_s}"
        )));
    }
    if vehicles.is_empty() {
        return Err(SynthError::InvalidOption("no vehicle model given".into()));
    }
    vehicles
        .iter()
        .enumerate()
        .map(|(i, v)| {
            v.validate()
                .map_err(|(section, key, reason)| SynthError::InvalidVehicle {
                    vertex: if vehicles.len() > 1 {
                        format!(" (vertex {})", i + 1)
                    } else {
                        String::new()
                    },
                    section,
                    key,
                    reason,
                })?;
            Ok(StateSpace::continuous(v).euler(td_s))
        })
        .collect()
}

/// Solves (14) for one K common to every vehicle in `vehicles` (one is the
/// paper's problem), and verifies it.
pub fn synthesize(vehicles: &[Vehicle], opts: SynthOptions) -> Result<Synthesis, SynthError> {
    let eps = opts.eps;
    for (name, value) in [("ε1", eps.eps1), ("ε2", eps.eps2)] {
        if !(value > 0.0 && value.is_finite()) {
            return Err(SynthError::InvalidOption(format!(
                "{name} must be a finite number > 0, got {value}"
            )));
        }
    }
    let models = discrete_models(vehicles, opts.td_s)?;
    single_threaded_blas();
    let started = Instant::now();
    let td = opts.td_s;

    // Pass 1: δ-operator congruence, variables in units of Td; where that
    // stalls (long Td, extreme ε), the same with other variable units.
    let mut pass1 = Err(SynthError::InvalidOption("no first pass".into()));
    for unit_exponent in FIRST_PASS_UNIT_EXPONENTS {
        pass1 = solve_pass(&models, eps, &Scaling::first_pass(td, unit_exponent));
        match &pass1 {
            Ok(_) | Err(SynthError::Infeasible { .. }) => break,
            Err(_) => continue,
        }
    }
    let pass1 = pass1?;
    // Pass 2: equilibrated around pass 1's answer.
    let second = Scaling::around(&models, td, eps, &pass1.variables);
    let pass2 = solve_pass(&models, eps, &second);

    let mut candidates = Vec::new();
    if let Ok(p) = pass2 {
        candidates.push(p);
    }
    candidates.push(pass1);
    let solve_ms = started.elapsed().as_secs_f64() * 1e3;
    let mut last_failure = None;
    for c in candidates {
        let verification = verify(&models, td, &c.variables, eps);
        if verification.passed() {
            return Ok(Synthesis {
                variables: c.variables,
                verification,
                solver_status: c.status,
                iterations: c.iterations,
                solve_ms,
            });
        }
        last_failure.get_or_insert(verification);
    }
    Err(SynthError::CheckFailed {
        verification: Box::new(last_failure.expect("at least one candidate")),
    })
}

impl Synthesis {
    /// The gain file for this result: K, Td, ε, the vehicle(s) it was made
    /// for with their fingerprints, the certificate and when it was made.
    pub fn gain_file(
        &self,
        td_s: f64,
        eps: Multipliers,
        nominal: &Vehicle,
        vertices: &[crate::model::vehicle::Vertex],
        models: &[StateSpace],
    ) -> crate::files::gain::GainFile {
        use crate::files::gain::{utc_text, Certificate, Design, GainFile, VertexRecord};
        use crate::model::analysis::{hinf_norm, spectral_radius, Output};
        let k = self
            .verification
            .gain
            .expect("a verified synthesis has a gain");
        let created = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let records = vertices
            .iter()
            .zip(models.iter().skip(1))
            .map(|(v, sys)| {
                let cl = sys.closed_loop(&k);
                VertexRecord {
                    name: v.name.clone(),
                    vehicle_fingerprint: v.vehicle.fingerprint(),
                    vehicle: v.vehicle,
                    spectral_radius: spectral_radius(&cl.a),
                    hinf_norm: hinf_norm(&cl, td_s, Output::All).norm,
                }
            })
            .collect();
        let v = &self.verification;
        GainFile {
            k: k.as_array(),
            td_s,
            source: "synth".into(),
            certificate: Some(Certificate {
                gamma: v.gamma,
                spectral_radius: v.spectral_radius,
                hinf_norm: v.hinf_norm,
                hinf_frequency_hz: v.hinf_frequency_hz,
                lmi_max_eig: v.lmi_max_eig,
                q_min_eig: v.q_min_eig,
                solver_status: self.solver_status.clone(),
            }),
            design: Some(Design {
                eps1: eps.eps1,
                eps2: eps.eps2,
                vehicle_fingerprint: nominal.fingerprint(),
                vehicle: *nominal,
                vertices: records,
                created_unix_s: created,
                created_utc: utc_text(created),
                solve_ms: self.solve_ms,
                tool: format!(
                    "damper-lab {} (clarabel, LMI (14))",
                    env!("CARGO_PKG_VERSION")
                ),
            }),
        }
    }
}

/// OpenBLAS's worker threads spin on matrices this small (16×16): one
/// thread is faster and leaves the machine alone.
///
/// One of the crate's `unsafe` blocks (an FFI call), allowed here by name.
#[allow(unsafe_code)]
fn single_threaded_blas() {
    extern "C" {
        fn openblas_set_num_threads(num_threads: std::os::raw::c_int);
    }
    static ONCE: std::sync::Once = std::sync::Once::new();
    // SAFETY: a plain setter of OpenBLAS's thread count, linked through
    // openblas-src; called once, before any BLAS call of ours.
    ONCE.call_once(|| unsafe { openblas_set_num_threads(1) });
}

/// Result of one Clarabel solve, already mapped back to (Q, F, G, γ²).
struct Pass {
    variables: LmiVariables,
    status: String,
    iterations: u32,
}

/// Variable units of the first pass, Td^e, tried in this order.
const FIRST_PASS_UNIT_EXPONENTS: [f64; 4] = [1.0, 1.5, 0.5, 2.0];

/// The exact transformation applied to (14) and the variable units.
struct Scaling {
    /// Physical variable = unit · solver variable.
    units: [f64; VARIABLES],
    /// Congruence T applied to the LMI matrix: T·M·Tᵀ.
    congruence: DMatrix<f64>,
    /// Required margin: T·M·Tᵀ ⪯ −margin·I.
    margin: f64,
    /// Q/unit_Q ⪰ q_floor·I.
    q_floor: f64,
}

/// The δ-operator congruence of the module documentation.
fn delta_congruence(td_s: f64) -> DMatrix<f64> {
    let mut t = DMatrix::<f64>::identity(LMI_SIZE, LMI_SIZE);
    let scale = 1.0 / td_s.sqrt();
    for i in 0..4 {
        // Row 3 block (offset 5) ← (row 3 + row 1) / √Td.
        t[(5 + i, 5 + i)] = scale;
        t[(5 + i, i)] = scale;
    }
    t
}

impl Scaling {
    fn first_pass(td_s: f64, unit_exponent: f64) -> Self {
        let mut units = [td_s.powf(unit_exponent); VARIABLES];
        units[GAMMA_SQ] = 1.0;
        // Blocks that carry Q or G (1, 3, 4, 6) are O(Td) in these units,
        // the γ² and −I blocks O(1): bring them together by 1/√Td.
        let mut d = DMatrix::<f64>::identity(LMI_SIZE, LMI_SIZE);
        for i in (0..4).chain(5..11).chain(14..16) {
            d[(i, i)] = 1.0 / td_s.sqrt();
        }
        Scaling {
            units,
            congruence: d * delta_congruence(td_s),
            margin: 0.0,
            q_floor: 0.0,
        }
    }

    /// Equilibrates around a previous answer: each variable group in the
    /// units of its largest entry there, and the LMI's diagonal brought to
    /// about one by D = diag(1/√|Mᵢᵢ|) after the δ congruence.
    fn around(models: &[StateSpace], td_s: f64, eps: Multipliers, v: &LmiVariables) -> Self {
        let group = |xs: &[f64], fallback: f64| {
            let m = xs.iter().fold(0.0f64, |a, x| a.max(x.abs()));
            if m > 0.0 && m.is_finite() {
                m
            } else {
                fallback
            }
        };
        let q_unit = group(v.q.as_slice(), td_s);
        let f_unit = group(v.f.as_slice(), td_s);
        let g_unit = group(v.g.as_slice(), td_s);
        let gamma_unit = group(&[v.gamma_sq], 1.0);
        let mut units = [0.0; VARIABLES];
        units[0..10].fill(q_unit);
        units[10..12].fill(f_unit);
        units[12..16].fill(g_unit);
        units[GAMMA_SQ] = gamma_unit;
        let delta = delta_congruence(td_s);
        // Diagonal magnitudes of the transformed matrix at the previous
        // answer, the largest over the vertices.
        let mut diag = [0.0f64; LMI_SIZE];
        for sys in models {
            let m = &delta * lmi_matrix(sys, v, eps) * delta.transpose();
            for (i, d) in diag.iter_mut().enumerate() {
                *d = d.max(m[(i, i)].abs());
            }
        }
        let floor = diag.iter().cloned().fold(0.0f64, f64::max) * 1e-12;
        let d = DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(
            LMI_SIZE,
            diag.iter()
                .map(|x| 1.0 / x.max(floor).max(f64::MIN_POSITIVE).sqrt()),
        ));
        Scaling {
            units,
            congruence: d * delta,
            margin: 1e-7,
            q_floor: 1e-9,
        }
    }

    fn variables(&self, x: &[f64]) -> LmiVariables {
        let p: Vec<f64> = x.iter().zip(&self.units).map(|(x, u)| x * u).collect();
        variables_from(&p)
    }
}

/// (Q, F, G, γ²) from the packed vector: Q's upper triangle column by column
/// (as Clarabel packs a PSD cone), F, G row by row, γ².
fn variables_from(p: &[f64]) -> LmiVariables {
    let mut q = Matrix4::zeros();
    let mut k = 0;
    for c in 0..4 {
        for r in 0..=c {
            q[(r, c)] = p[k];
            q[(c, r)] = p[k];
            k += 1;
        }
    }
    LmiVariables {
        q,
        f: Matrix1x2::new(p[10], p[11]),
        g: Matrix2::new(p[12], p[13], p[14], p[15]),
        gamma_sq: p[GAMMA_SQ],
    }
}

/// Clarabel's packing of a symmetric matrix: upper triangle, column-major,
/// off-diagonal entries × √2.
fn svec(m: &DMatrix<f64>) -> Vec<f64> {
    let n = m.nrows();
    let mut out = Vec::with_capacity(n * (n + 1) / 2);
    for c in 0..n {
        for r in 0..=c {
            let v = 0.5 * (m[(r, c)] + m[(c, r)]);
            out.push(if r == c {
                v
            } else {
                v * std::f64::consts::SQRT_2
            });
        }
    }
    out
}

fn solve_pass(
    models: &[StateSpace],
    eps: Multipliers,
    scaling: &Scaling,
) -> Result<Pass, SynthError> {
    let t = &scaling.congruence;
    let tt = t.transpose();
    // The LMI is affine: M(x) = M(0) + Σ xᵢ·(M(eᵢ) − M(0)); its columns are
    // taken by evaluating the assembly at unit vectors, so the solver sees
    // exactly the matrix that `verify` checks.
    let zero = variables_from(&[0.0; VARIABLES]);
    let mut rows_b: Vec<f64> = Vec::new();
    let mut columns: Vec<Vec<f64>> = vec![Vec::new(); VARIABLES];
    let mut cones = Vec::new();
    for sys in models {
        let m0 = t * lmi_matrix(sys, &zero, eps) * &tt;
        // s = −T·M(x)·Tᵀ − margin·I ⪰ 0  ⇔  A·x + s = b with
        // b = svec(−T·M0·Tᵀ − margin·I), A[:, i] = svec(T·Mᵢ·Tᵀ).
        let b = svec(&(-&m0 - DMatrix::identity(LMI_SIZE, LMI_SIZE) * scaling.margin));
        for (i, column) in columns.iter_mut().enumerate() {
            let mut e = [0.0; VARIABLES];
            e[i] = scaling.units[i];
            let mi = t * lmi_matrix(sys, &variables_from(&e), eps) * &tt - &m0;
            column.extend(svec(&mi));
        }
        rows_b.extend(b);
        cones.push(SupportedConeT::PSDTriangleConeT(LMI_SIZE));
    }
    // Q/unit ⪰ q_floor·I: s = svec(Q/unit − q_floor·I).
    let mut q_floor = DMatrix::<f64>::zeros(4, 4);
    q_floor.fill_diagonal(-scaling.q_floor);
    rows_b.extend(svec(&q_floor));
    for (i, column) in columns.iter_mut().enumerate() {
        let mut e = [0.0; VARIABLES];
        if i < 10 {
            e[i] = 1.0;
        }
        let q = variables_from(&e).q;
        let qd = DMatrix::from_fn(4, 4, |r, c| -q[(r, c)]);
        column.extend(svec(&qd));
    }
    cones.push(SupportedConeT::PSDTriangleConeT(4));

    let n_rows = rows_b.len();
    let mut colptr = vec![0usize];
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    for column in &columns {
        for (r, &v) in column.iter().enumerate() {
            if v != 0.0 {
                rowval.push(r);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    let a = CscMatrix::new(n_rows, VARIABLES, colptr, rowval, nzval);
    let p = CscMatrix::<f64>::zeros((VARIABLES, VARIABLES));
    let mut q = vec![0.0; VARIABLES];
    q[GAMMA_SQ] = 1.0; // minimise γ²
    let settings = DefaultSettings {
        verbose: std::env::var_os("DAMPER_SYNTH_VERBOSE").is_some(),
        max_iter: 200,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&p, &q, &a, &rows_b, &cones, settings).map_err(|e| {
        SynthError::NotConverged {
            status: format!("solver set-up failed: {e:?}"),
            eps1: eps.eps1,
            eps2: eps.eps2,
        }
    })?;
    solver.solve();
    let status = solver.solution.status;
    let status_text = format!("{status:?}");
    match status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => Ok(Pass {
            variables: scaling.variables(&solver.solution.x),
            status: status_text,
            iterations: solver.solution.iterations,
        }),
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            Err(SynthError::Infeasible {
                status: status_text,
                eps1: eps.eps1,
                eps2: eps.eps2,
            })
        }
        _ => Err(SynthError::NotConverged {
            status: status_text,
            eps1: eps.eps1,
            eps2: eps.eps2,
        }),
    }
}

/// The result of [`search_multipliers`].
#[derive(Debug, Clone, PartialEq)]
pub struct EpsSearch {
    /// The synthesis with the smallest verified γ.
    pub best: Synthesis,
    /// The ε1, ε2 that gave it.
    pub eps: Multipliers,
    /// Solves tried, and how many gave a verified gain.
    pub tried: usize,
    /// Solves that gave a verified gain.
    pub verified: usize,
}

/// Searches ε1, ε2 for the smallest verified γ: a logarithmic grid over
/// 10⁻¹…10⁴ (half-decade steps) seeded with the paper's 200/200, then a
/// pattern search that halves its step down to a sixteenth of a decade.
/// Every candidate is verified; only verified ones compete.
pub fn search_multipliers(vehicles: &[Vehicle], td_s: f64) -> Result<EpsSearch, SynthError> {
    // Bad input is reported once, not as a grid of failures.
    discrete_models(vehicles, td_s)?;
    let mut tried = 0;
    let mut verified = 0;
    let mut best: Option<(Multipliers, Synthesis)> = None;
    let mut attempt = |eps: Multipliers, best: &mut Option<(Multipliers, Synthesis)>| -> bool {
        tried += 1;
        let Ok(s) = synthesize(vehicles, SynthOptions { td_s, eps }) else {
            return false;
        };
        verified += 1;
        let better = best
            .as_ref()
            .is_none_or(|(_, b)| s.verification.gamma < b.verification.gamma);
        if better {
            *best = Some((eps, s));
        }
        better
    };
    attempt(Multipliers::PAPER, &mut best);
    for i in -2..=8 {
        for j in -2..=8 {
            let eps = Multipliers {
                eps1: 10f64.powf(i as f64 * 0.5),
                eps2: 10f64.powf(j as f64 * 0.5),
            };
            attempt(eps, &mut best);
        }
    }
    let mut step = 0.25; // decades
    while step >= 1.0 / 16.0 {
        while let Some(centre) = best.as_ref().map(|(e, _)| *e) {
            let improved = [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)]
                .into_iter()
                .any(|(d1, d2)| {
                    let eps = Multipliers {
                        eps1: centre.eps1 * 10f64.powf(d1 * step),
                        eps2: centre.eps2 * 10f64.powf(d2 * step),
                    };
                    attempt(eps, &mut best)
                });
            if !improved {
                break;
            }
        }
        step /= 2.0;
    }
    match best {
        Some((eps, best)) => Ok(EpsSearch {
            best,
            eps,
            tried,
            verified,
        }),
        None => Err(SynthError::Infeasible {
            status: format!("no verified solution in {tried} tries over ε1, ε2 ∈ [0.1, 1e4]"),
            eps1: f64::NAN,
            eps2: f64::NAN,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::control::OutputFeedbackGain;

    #[test]
    fn svec_packs_like_clarabel() {
        let m = DMatrix::from_row_slice(3, 3, &[1., 2., 4., 2., 3., 5., 4., 5., 6.]);
        let s = svec(&m);
        let r2 = std::f64::consts::SQRT_2;
        assert_eq!(s, vec![1., 2. * r2, 3., 4. * r2, 5. * r2, 6.]);
    }

    #[test]
    fn paper_problem_solves_and_verifies() {
        let s = synthesize(&[Vehicle::paper()], SynthOptions::default()).unwrap();
        let k = s.verification.gain.unwrap();
        eprintln!("{s:#?}");
        let paper = OutputFeedbackGain::PAPER;
        assert!(s.verification.passed());
        assert!(
            k.deflection_n_per_m < 0.0 && k.deflection_rate_ns_per_m > 0.0,
            "{k:?}"
        );
        let _ = paper;
    }
}
