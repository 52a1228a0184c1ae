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
use crate::offline::lmi::{
    plant_lmi_matrix, verify_plants, LmiVariables, Multipliers, Plant, Variables, Verification,
};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::DMatrix;
use std::time::Instant;

/// Number of decision variables of the quarter car: Q (10), F (2), G (4), γ² (1).
pub const VARIABLES: usize = 17;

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
        /// The last iterate, when the solver stopped on a numerical error
        /// or its iteration limit (it may seed a second pass).
        #[doc(hidden)]
        last: Option<Box<UnconvergedPass>>,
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
    let plants: Vec<Plant> = models.iter().map(Plant::from_state_space).collect();
    let s = synthesize_plants(&plants, &GainStructure::full(1, 2), opts)?;
    Ok(Synthesis {
        variables: LmiVariables::from_general(&s.variables),
        verification: s.verification,
        solver_status: s.solver_status,
        iterations: s.iterations,
        solve_ms: s.solve_ms,
    })
}

/// Which entries of F (m×p) and G (p×p) are free, and which of them are one
/// and the same unknown: `Some(j)` is free variable j, `None` a structural
/// zero. A block-diagonal F and G give a block-diagonal K = F·G⁻¹, and two
/// blocks that share their variables give the same gain.
#[derive(Debug, Clone, PartialEq)]
pub struct GainStructure {
    /// F's entries, row-major, m×p.
    pub f: Vec<Vec<Option<usize>>>,
    /// G's entries, row-major, p×p.
    pub g: Vec<Vec<Option<usize>>>,
    /// Number of free variables.
    pub free: usize,
}

impl GainStructure {
    /// Every entry of F (m×p) and G (p×p) free and distinct: the paper's case.
    pub fn full(m: usize, p: usize) -> Self {
        let f = (0..m)
            .map(|r| (0..p).map(|c| Some(r * p + c)).collect())
            .collect();
        let g = (0..p)
            .map(|r| (0..p).map(|c| Some(m * p + r * p + c)).collect())
            .collect();
        GainStructure {
            f,
            g,
            free: m * p + p * p,
        }
    }

    fn is_f(&self, j: usize) -> bool {
        self.f.iter().flatten().any(|e| *e == Some(j))
    }
}

/// A solved and verified synthesis for plants of any size.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantSynthesis {
    /// The solution (Q, F, G, γ²).
    pub variables: Variables,
    /// The independent check it passed.
    pub verification: Verification,
    /// Clarabel's status of the pass that gave the answer.
    pub solver_status: String,
    /// Clarabel's iterations in that pass.
    pub iterations: u32,
    /// Wall time of all passes, ms.
    pub solve_ms: f64,
}

/// Solves (14) for one K (of `structure`) common to every discrete plant
/// in `plants`, all at `opts.td_s`, and verifies it with
/// [`verify_plants`].
pub fn synthesize_plants(
    plants: &[Plant],
    structure: &GainStructure,
    opts: SynthOptions,
) -> Result<PlantSynthesis, SynthError> {
    synthesize_plants_from(plants, structure, opts, &FIRST_PASS_UNIT_EXPONENTS)
}

/// Variable units of the first pass for plants augmented with weighting
/// filters, Td^e, tried in this order: their Q is smaller than the bare
/// quarter car's, and Td² lands first where Td¹ ends in a numerical error.
pub const WEIGHTED_FIRST_PASS_UNIT_EXPONENTS: [f64; 5] = [2.0, 1.5, 2.5, 1.0, 0.5];

/// [`synthesize_plants`] with the first pass's variable units Td^e tried in
/// the order of `unit_exponents`.
pub fn synthesize_plants_from(
    plants: &[Plant],
    structure: &GainStructure,
    opts: SynthOptions,
    unit_exponents: &[f64],
) -> Result<PlantSynthesis, SynthError> {
    let eps = opts.eps;
    for (name, value) in [("ε1", eps.eps1), ("ε2", eps.eps2)] {
        if !(value > 0.0 && value.is_finite()) {
            return Err(SynthError::InvalidOption(format!(
                "{name} must be a finite number > 0, got {value}"
            )));
        }
    }
    if plants.is_empty() {
        return Err(SynthError::InvalidOption("no plant given".into()));
    }
    single_threaded_blas();
    let started = Instant::now();
    let td = opts.td_s;
    let layout = Layout::of(&plants[0], structure);

    // Pass 1: δ-operator congruence, variables in units of Td; where that
    // stalls (long Td, extreme ε), the same with other variable units.
    // A pass that stopped short of convergence (a numerical error next to
    // the optimum) still seeds pass 2 when no other unit converges: pass 2
    // is equilibrated around it, and every candidate is verified anyway.
    let mut pass1 = Err(SynthError::InvalidOption("no first pass".into()));
    let mut unconverged_seed = None;
    for &unit_exponent in unit_exponents {
        pass1 = solve_pass(
            plants,
            eps,
            &layout,
            &Scaling::first_pass(&plants[0], &layout, td, unit_exponent),
        );
        match &mut pass1 {
            Ok(_) | Err(SynthError::Infeasible { .. }) => break,
            Err(SynthError::NotConverged { last, .. }) => {
                if unconverged_seed.is_none() {
                    unconverged_seed = last.take();
                }
                continue;
            }
            Err(_) => continue,
        }
    }
    let pass1 = match (pass1, unconverged_seed) {
        (Ok(p), _) => p,
        (Err(SynthError::NotConverged { .. }), Some(seed)) => *seed,
        (Err(e), _) => return Err(e),
    };
    // Pass 2: equilibrated around pass 1's answer.
    let second = Scaling::around(
        plants,
        &layout,
        td,
        eps,
        &pass1.variables,
        SECOND_PASS_MARGIN,
    );
    let pass2 = solve_pass(plants, eps, &layout, &second);

    let mut candidates = Vec::new();
    if let Ok(p) = pass2 {
        candidates.push(p);
    }
    candidates.push(pass1);
    let mut last_failure = None;
    for c in &candidates {
        let verification = verify_plants(plants, td, &c.variables, eps);
        if verification.passed() {
            return Ok(PlantSynthesis {
                variables: c.variables.clone(),
                verification,
                solver_status: c.status.clone(),
                iterations: c.iterations,
                solve_ms: started.elapsed().as_secs_f64() * 1e3,
            });
        }
        last_failure.get_or_insert(verification);
    }
    // Neither landed strictly inside (14) (an optimum on the boundary,
    // rounded to its outside): equilibrate again around the best point
    // and ask for a wider margin, up to twice.
    let mut seed = candidates.swap_remove(0);
    for margin in EXTRA_PASS_MARGINS {
        let scaling = Scaling::around(plants, &layout, td, eps, &seed.variables, margin);
        let Ok(pass) = solve_pass(plants, eps, &layout, &scaling) else {
            break;
        };
        let verification = verify_plants(plants, td, &pass.variables, eps);
        if verification.passed() {
            return Ok(PlantSynthesis {
                variables: pass.variables,
                verification,
                solver_status: pass.status,
                iterations: pass.iterations,
                solve_ms: started.elapsed().as_secs_f64() * 1e3,
            });
        }
        seed = pass;
    }
    Err(SynthError::CheckFailed {
        verification: Box::new(last_failure.expect("at least one candidate")),
    })
}

/// Margin of the second pass inside (14), next to the equilibrated unit
/// diagonal.
const SECOND_PASS_MARGIN: f64 = 1e-7;

/// Margins of the further passes when the second one's point fails the
/// check.
const EXTRA_PASS_MARGINS: [f64; 2] = [1e-6, 1e-5];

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
        use crate::files::gain::{utc_text, Design, GainFile, VertexRecord};
        use crate::model::analysis::{hinf_norm, spectral_radius, Output};
        let k = self
            .verification
            .gain
            .expect("a verified synthesis has a gain");
        let created = unix_now_s();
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
            certificate: Some(certificate(v, &self.solver_status)),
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
                axle: None,
                weights: None,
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

/// The last iterate of a solve that did not converge.
pub type UnconvergedPass = Pass;

/// Result of one Clarabel solve, already mapped back to (Q, F, G, γ²).
#[derive(Debug, Clone, PartialEq)]
pub struct Pass {
    /// (Q, F, G, γ²) of the pass.
    pub variables: Variables,
    /// Clarabel's status.
    pub status: String,
    /// Clarabel's iterations.
    pub iterations: u32,
}

/// Variable units of the first pass, Td^e, tried in this order.
const FIRST_PASS_UNIT_EXPONENTS: [f64; 4] = [1.0, 1.5, 0.5, 2.0];

/// How the decision vector is packed: Q's upper triangle column by column
/// (as Clarabel packs a PSD cone), the free entries of F and G, γ².
struct Layout {
    n: usize,
    m: usize,
    p: usize,
    structure: GainStructure,
}

impl Layout {
    fn of(plant: &Plant, structure: &GainStructure) -> Self {
        Layout {
            n: plant.states(),
            m: plant.b.ncols(),
            p: plant.c_y.nrows(),
            structure: structure.clone(),
        }
    }

    fn q_len(&self) -> usize {
        self.n * (self.n + 1) / 2
    }

    fn len(&self) -> usize {
        self.q_len() + self.structure.free + 1
    }

    fn gamma_sq(&self) -> usize {
        self.len() - 1
    }

    /// (Q, F, G, γ²) from the packed vector.
    fn variables(&self, x: &[f64]) -> Variables {
        let n = self.n;
        let mut q = DMatrix::zeros(n, n);
        let mut k = 0;
        for c in 0..n {
            for r in 0..=c {
                q[(r, c)] = x[k];
                q[(c, r)] = x[k];
                k += 1;
            }
        }
        let free = &x[self.q_len()..self.q_len() + self.structure.free];
        let entry = |e: &Option<usize>| e.map_or(0.0, |j| free[j]);
        let f = DMatrix::from_fn(self.m, self.p, |r, c| entry(&self.structure.f[r][c]));
        let g = DMatrix::from_fn(self.p, self.p, |r, c| entry(&self.structure.g[r][c]));
        Variables {
            q,
            f,
            g,
            gamma_sq: x[self.gamma_sq()],
        }
    }
}

/// The exact transformation applied to (14) and the variable units.
struct Scaling {
    /// Physical variable = unit · solver variable.
    units: Vec<f64>,
    /// Congruence T applied to the LMI matrix: T·M·Tᵀ.
    congruence: DMatrix<f64>,
    /// Required margin: T·M·Tᵀ ⪯ −margin·I.
    margin: f64,
    /// Q/unit_Q ⪰ q_floor·I.
    q_floor: f64,
}

/// The δ-operator congruence of the module documentation.
fn delta_congruence(plant: &Plant, td_s: f64) -> DMatrix<f64> {
    let size = plant.lmi_size();
    let n = plant.states();
    let [r1, _, r3, _, _, _] = plant.block_offsets();
    let mut t = DMatrix::<f64>::identity(size, size);
    let scale = 1.0 / td_s.sqrt();
    for i in 0..n {
        // Block row 3 ← (block row 3 + block row 1) / √Td.
        t[(r3 + i, r3 + i)] = scale;
        t[(r3 + i, r1 + i)] = scale;
    }
    t
}

impl Scaling {
    fn first_pass(plant: &Plant, layout: &Layout, td_s: f64, unit_exponent: f64) -> Self {
        let mut units = vec![td_s.powf(unit_exponent); layout.len()];
        units[layout.gamma_sq()] = 1.0;
        // Blocks that carry Q or G (1, 3, 4, 6) are O(Td) in these units,
        // the γ² and −I blocks O(1): bring them together by 1/√Td.
        let size = plant.lmi_size();
        let sizes = plant.block_sizes();
        let offsets = plant.block_offsets();
        let mut d = DMatrix::<f64>::identity(size, size);
        for block in [0, 2, 3, 5] {
            for i in offsets[block]..offsets[block] + sizes[block] {
                d[(i, i)] = 1.0 / td_s.sqrt();
            }
        }
        Scaling {
            units,
            congruence: d * delta_congruence(plant, td_s),
            margin: 0.0,
            q_floor: 0.0,
        }
    }

    /// Equilibrates around a previous answer: each variable group in the
    /// units of its largest entry there, and the LMI's diagonal brought to
    /// about one by D = diag(1/√|Mᵢᵢ|) after the δ congruence.
    fn around(
        models: &[Plant],
        layout: &Layout,
        td_s: f64,
        eps: Multipliers,
        v: &Variables,
        margin: f64,
    ) -> Self {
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
        let mut units = vec![0.0; layout.len()];
        units[0..layout.q_len()].fill(q_unit);
        for j in 0..layout.structure.free {
            units[layout.q_len() + j] = if layout.structure.is_f(j) {
                f_unit
            } else {
                g_unit
            };
        }
        units[layout.gamma_sq()] = gamma_unit;
        let delta = delta_congruence(&models[0], td_s);
        let size = models[0].lmi_size();
        // Diagonal magnitudes of the transformed matrix at the previous
        // answer, the largest over the vertices.
        let mut diag = vec![0.0f64; size];
        for sys in models {
            let m = &delta * plant_lmi_matrix(sys, v, eps) * delta.transpose();
            for (i, d) in diag.iter_mut().enumerate() {
                *d = d.max(m[(i, i)].abs());
            }
        }
        let floor = diag.iter().cloned().fold(0.0f64, f64::max) * 1e-12;
        let d = DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(
            size,
            diag.iter()
                .map(|x| 1.0 / x.max(floor).max(f64::MIN_POSITIVE).sqrt()),
        ));
        Scaling {
            units,
            congruence: d * delta,
            margin,
            q_floor: 1e-9,
        }
    }

    fn variables(&self, layout: &Layout, x: &[f64]) -> Variables {
        let p: Vec<f64> = x.iter().zip(&self.units).map(|(x, u)| x * u).collect();
        layout.variables(&p)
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
    models: &[Plant],
    eps: Multipliers,
    layout: &Layout,
    scaling: &Scaling,
) -> Result<Pass, SynthError> {
    let t = &scaling.congruence;
    let tt = t.transpose();
    let nvar = layout.len();
    let size = models[0].lmi_size();
    let n = layout.n;
    // The LMI is affine: M(x) = M(0) + Σ xᵢ·(M(eᵢ) − M(0)); its columns are
    // taken by evaluating the assembly at unit vectors, so the solver sees
    // exactly the matrix that `verify` checks.
    let zero = layout.variables(&vec![0.0; nvar]);
    let mut rows_b: Vec<f64> = Vec::new();
    let mut columns: Vec<Vec<f64>> = vec![Vec::new(); nvar];
    let mut cones = Vec::new();
    for sys in models {
        let m0 = t * plant_lmi_matrix(sys, &zero, eps) * &tt;
        // s = −T·M(x)·Tᵀ − margin·I ⪰ 0  ⇔  A·x + s = b with
        // b = svec(−T·M0·Tᵀ − margin·I), A[:, i] = svec(T·Mᵢ·Tᵀ).
        let b = svec(&(-&m0 - DMatrix::identity(size, size) * scaling.margin));
        for (i, column) in columns.iter_mut().enumerate() {
            let mut e = vec![0.0; nvar];
            e[i] = scaling.units[i];
            let mi = t * plant_lmi_matrix(sys, &layout.variables(&e), eps) * &tt - &m0;
            column.extend(svec(&mi));
        }
        rows_b.extend(b);
        cones.push(SupportedConeT::PSDTriangleConeT(size));
    }
    // Q/unit ⪰ q_floor·I: s = svec(Q/unit − q_floor·I).
    let mut q_floor = DMatrix::<f64>::zeros(n, n);
    q_floor.fill_diagonal(-scaling.q_floor);
    rows_b.extend(svec(&q_floor));
    for (i, column) in columns.iter_mut().enumerate() {
        let mut e = vec![0.0; nvar];
        if i < layout.q_len() {
            e[i] = 1.0;
        }
        let q = layout.variables(&e).q;
        column.extend(svec(&(-q)));
    }
    cones.push(SupportedConeT::PSDTriangleConeT(n));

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
    let a = CscMatrix::new(n_rows, nvar, colptr, rowval, nzval);
    let p = CscMatrix::<f64>::zeros((nvar, nvar));
    let mut q = vec![0.0; nvar];
    q[layout.gamma_sq()] = 1.0; // minimise γ²
    let settings = DefaultSettings {
        verbose: std::env::var_os("DAMPER_SYNTH_VERBOSE").is_some(),
        max_iter: 200,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&p, &q, &a, &rows_b, &cones, settings).map_err(|e| {
        SynthError::NotConverged {
            last: None,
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
            variables: scaling.variables(layout, &solver.solution.x),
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
        _ => {
            let x = &solver.solution.x;
            let last = x.iter().all(|v| v.is_finite()).then(|| {
                Box::new(Pass {
                    variables: scaling.variables(layout, x),
                    status: status_text.clone(),
                    iterations: solver.solution.iterations,
                })
            });
            Err(SynthError::NotConverged {
                last,
                status: status_text,
                eps1: eps.eps1,
                eps2: eps.eps2,
            })
        }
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

/// The certificate a gain file carries: the independent check's figures
/// and the status of the solver pass that gave the answer.
pub(crate) fn certificate(
    v: &Verification,
    solver_status: &str,
) -> crate::files::gain::Certificate {
    crate::files::gain::Certificate {
        gamma: v.gamma,
        spectral_radius: v.spectral_radius,
        hinf_norm: v.hinf_norm,
        hinf_frequency_hz: v.hinf_frequency_hz,
        lmi_max_eig: v.lmi_max_eig,
        q_min_eig: v.q_min_eig,
        solver_status: solver_status.to_string(),
    }
}

/// Seconds since the Unix epoch, a gain file's `created_unix_s` (0 on a
/// clock before 1970).
pub(crate) fn unix_now_s() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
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
