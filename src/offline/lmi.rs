//! Theorem 1's LMI (14), assembled from a candidate (Q, F, G, γ²), and the
//! certificate check that every synthesised gain must pass before it is
//! written. Nothing here calls a solver: the check rebuilds the LMI from the
//! vehicle's matrices and the candidate, and judges it by its eigenvalues, the
//! closed loop's spectral radius and an independent H∞ computation
//! ([`crate::model::analysis`]). A solver that returns a wrong point, or a file
//! whose numbers were edited, fails here.
//!
//! Block layout of (14) (He(X) = X + Xᵀ, the upper triangle by symmetry):
//!
//! ```text
//! row  size  blocks
//! 1    4     −Q
//! 2    1     0                 −γ²
//! 3    4     Ad·Q + Bd·F·Cy     Bωd   −Q
//! 4    2     Cy·Q − G·Cy        0     ε1·Fᵀ·Bdᵀ   −ε1·He(G)
//! 5    3     Cz·Q + Dz·F·Cy     0     0           0            −I
//! 6    2     Cy·Q − G·Cy        0     0           0            ε2·Fᵀ·Dzᵀ   −ε2·He(G)
//! ```
//!
//! The matrices are of any size ([`Plant`]): the quarter car of eq. (7) has
//! n = 4 states, one input, two measurements and three outputs, and a plant
//! augmented with weighting filters ([`crate::offline::weighting`]) has
//! more states and the same two measurements. With n states, m inputs, w
//! road inputs, p measurements and r performance outputs the block rows
//! have sizes n, w, n, p, r, p; Q is n×n, F m×p and G p×p, so K = F·G⁻¹
//! acts on the measurements y = Cy·x only, whatever the states are. The
//! proof's congruences use nothing but K·G = F: Bd·K·Cy·Q = Bd·F·Cy +
//! Bd·K·(Cy·Q − G·Cy), and the two ε-rows bound that remainder.

use crate::core::control::OutputFeedbackGain;
use crate::model::analysis::{hinf_norm_dyn, spectral_radius_dyn, DynLoop};
use crate::model::state_space::StateSpace;
use nalgebra::{DMatrix, Matrix1x2, Matrix2, Matrix4, SymmetricEigen};

/// Size of the quarter car's LMI matrix: 4 + 1 + 4 + 2 + 3 + 2.
pub const LMI_SIZE: usize = 16;

/// Offsets of the six block rows of the quarter car's LMI.
pub const BLOCK_OFFSETS: [usize; 6] = [0, 4, 5, 9, 11, 14];

/// A discrete (or continuous) plant of any size for Theorem 1:
/// x⁺ = A·x + B·u + Bω·ω, y = Cy·x, z = Cz·x + Dz·u.
#[derive(Debug, Clone, PartialEq)]
pub struct Plant {
    /// A (or Ad), n×n.
    pub a: DMatrix<f64>,
    /// B (or Bd), n×m: where the controllable forces enter.
    pub b: DMatrix<f64>,
    /// Bω (or Bωd), n×w: where the road velocities enter.
    pub b_road: DMatrix<f64>,
    /// Cy, p×n: the measurements the gain may use.
    pub c_y: DMatrix<f64>,
    /// Cz, r×n: the performance outputs.
    pub c_z: DMatrix<f64>,
    /// Dz, r×m.
    pub d_z: DMatrix<f64>,
}

impl Plant {
    /// The quarter car's matrices of eq. (7) as they stand.
    pub fn from_state_space(sys: &StateSpace) -> Self {
        Plant {
            a: to_d(&sys.a),
            b: to_d(&sys.b),
            b_road: to_d(&sys.b_road),
            c_y: to_d(&sys.c_y),
            c_z: to_d(&sys.c_z),
            d_z: to_d(&sys.d_z),
        }
    }

    /// Number of states n.
    pub fn states(&self) -> usize {
        self.a.nrows()
    }

    /// Euler discretisation (9)–(11) of a continuous plant.
    pub fn euler(&self, td_s: f64) -> Self {
        let n = self.states();
        Plant {
            a: DMatrix::identity(n, n) + &self.a * td_s,
            b: &self.b * td_s,
            b_road: &self.b_road * td_s,
            ..self.clone()
        }
    }

    /// Sizes of the six block rows: n, w, n, p, r, p.
    pub fn block_sizes(&self) -> [usize; 6] {
        let n = self.states();
        let p = self.c_y.nrows();
        [n, self.b_road.ncols(), n, p, self.c_z.nrows(), p]
    }

    /// Offsets of the six block rows.
    pub fn block_offsets(&self) -> [usize; 6] {
        let s = self.block_sizes();
        let mut o = [0; 6];
        for i in 1..6 {
            o[i] = o[i - 1] + s[i - 1];
        }
        o
    }

    /// Size of the LMI matrix: 2n + w + 2p + r.
    pub fn lmi_size(&self) -> usize {
        self.block_sizes().iter().sum()
    }

    /// Closed loop with u = K·y (K m×p): (A + B·K·Cy, Bω, Cz + Dz·K·Cy).
    pub fn closed_loop(&self, k: &DMatrix<f64>) -> DynLoop {
        let kcy = k * &self.c_y;
        DynLoop {
            a: &self.a + &self.b * &kcy,
            b: self.b_road.clone(),
            c: &self.c_z + &self.d_z * &kcy,
        }
    }
}

/// The decision variables of (14) for a plant of any size.
#[derive(Debug, Clone, PartialEq)]
pub struct Variables {
    /// Q = Qᵀ > 0, n×n.
    pub q: DMatrix<f64>,
    /// F, m×p.
    pub f: DMatrix<f64>,
    /// G, p×p.
    pub g: DMatrix<f64>,
    /// γ².
    pub gamma_sq: f64,
}

impl Variables {
    /// K = F·G⁻¹ (m×p), or `None` when G is singular or K not finite.
    pub fn gain_matrix(&self) -> Option<DMatrix<f64>> {
        let g_inv = self.g.clone().try_inverse()?;
        let k = &self.f * g_inv;
        k.iter().all(|x| x.is_finite()).then_some(k)
    }
}

/// The decision variables of (14) for the quarter car (n = 4).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmiVariables {
    /// Q = Qᵀ > 0, 4×4.
    pub q: Matrix4<f64>,
    /// F, 1×2.
    pub f: Matrix1x2<f64>,
    /// G, 2×2 (not symmetric in general; He(G) > 0 makes it invertible).
    pub g: Matrix2<f64>,
    /// γ².
    pub gamma_sq: f64,
}

impl LmiVariables {
    /// K = F·G⁻¹, or `None` when G is singular.
    pub fn gain(&self) -> Option<OutputFeedbackGain> {
        gain_of(&self.general().gain_matrix()?)
    }

    /// The same variables as dynamic matrices.
    pub fn general(&self) -> Variables {
        Variables {
            q: to_d(&self.q),
            f: to_d(&self.f),
            g: to_d(&self.g),
            gamma_sq: self.gamma_sq,
        }
    }

    /// Back from dynamic matrices of the quarter car's sizes.
    pub fn from_general(v: &Variables) -> Self {
        LmiVariables {
            q: Matrix4::from_fn(|r, c| v.q[(r, c)]),
            f: Matrix1x2::from_fn(|r, c| v.f[(r, c)]),
            g: Matrix2::from_fn(|r, c| v.g[(r, c)]),
            gamma_sq: v.gamma_sq,
        }
    }
}

/// A 1×2 gain matrix as the controller's gain; `None` for another shape.
pub fn gain_of(k: &DMatrix<f64>) -> Option<OutputFeedbackGain> {
    (k.shape() == (1, 2) && k.iter().all(|x| x.is_finite())).then(|| OutputFeedbackGain {
        deflection_n_per_m: k[0],
        deflection_rate_ns_per_m: k[1],
    })
}

/// The multipliers ε1, ε2 of (14).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Multipliers {
    /// ε1: weight of the Bd coupling in block row 4.
    pub eps1: f64,
    /// ε2: weight of the Dz coupling in block row 6.
    pub eps2: f64,
}

impl Multipliers {
    /// The paper's choice.
    pub const PAPER: Multipliers = Multipliers {
        eps1: 200.0,
        eps2: 200.0,
    };
}

/// The 16×16 matrix of (14) for the discrete quarter car `sys` (Euler,
/// eqs. 9–11).
pub fn lmi_matrix(sys: &StateSpace, v: &LmiVariables, eps: Multipliers) -> DMatrix<f64> {
    plant_lmi_matrix(&Plant::from_state_space(sys), &v.general(), eps)
}

/// The matrix of (14) for a discrete plant of any size.
pub fn plant_lmi_matrix(sys: &Plant, v: &Variables, eps: Multipliers) -> DMatrix<f64> {
    let size = sys.lmi_size();
    let [_, sw, sn, _, sr, _] = sys.block_sizes();
    let mut m = DMatrix::<f64>::zeros(size, size);
    let [r1, r2, r3, r4, r5, r6] = sys.block_offsets();
    let q = &v.q;
    let fcy = &v.f * &sys.c_y; // m×n
    let cyq_gcy = &sys.c_y * q - &v.g * &sys.c_y; // p×n
    let he_g = &v.g + v.g.transpose();
    let mut put = |row: usize, col: usize, block: DMatrix<f64>| {
        m.view_mut((row, col), block.shape()).copy_from(&block);
    };
    put(r1, r1, -q);
    put(r2, r2, DMatrix::<f64>::identity(sw, sw) * -v.gamma_sq);
    put(r3, r1, &sys.a * q + &sys.b * &fcy);
    put(r3, r2, sys.b_road.clone());
    put(r3, r3, -q);
    put(r4, r1, cyq_gcy.clone());
    put(r4, r3, v.f.transpose() * sys.b.transpose() * eps.eps1);
    put(r4, r4, &he_g * -eps.eps1);
    put(r5, r1, &sys.c_z * q + &sys.d_z * &fcy);
    put(r5, r5, -DMatrix::<f64>::identity(sr, sr));
    put(r6, r1, cyq_gcy);
    put(r6, r5, v.f.transpose() * sys.d_z.transpose() * eps.eps2);
    put(r6, r6, &he_g * -eps.eps2);
    let _ = sn;
    // Mirror the lower triangle (the diagonal blocks are symmetric already).
    for r in 0..size {
        for c in (r + 1)..size {
            m[(r, c)] = m[(c, r)];
        }
    }
    m
}

fn to_d<R, C, S>(x: &nalgebra::Matrix<f64, R, C, S>) -> DMatrix<f64>
where
    R: nalgebra::Dim,
    C: nalgebra::Dim,
    S: nalgebra::RawStorage<f64, R, C>,
{
    DMatrix::from_fn(x.nrows(), x.ncols(), |r, c| x[(r, c)])
}

/// Largest eigenvalue of the LMI matrix after the diagonal congruence
/// D·M·D, D = diag(1/√|Mᵢᵢ|), which the check derives from M itself. By
/// Sylvester's law of inertia D·M·D is negative definite exactly when M is,
/// and its eigenvalues are well determined where M's are not: at Td = 1 ms
/// the entries of M span twelve orders of magnitude, so the largest
/// eigenvalue of M itself (≈ −1e-16 next to entries of 400) is below the
/// rounding of the eigen-solver, while D·M·D has a unit diagonal and its
/// eigenvalues are accurate to ≈ 1e-15. `None` when a diagonal entry is not
/// negative (then M is not negative definite at all).
pub fn equilibrated_max_eigenvalue(m: &DMatrix<f64>) -> Option<f64> {
    let n = m.nrows();
    if (0..n).any(|i| !(m[(i, i)] < 0.0)) {
        return None;
    }
    let d: Vec<f64> = (0..n).map(|i| 1.0 / m[(i, i)].abs().sqrt()).collect();
    let scaled = DMatrix::from_fn(n, n, |r, c| m[(r, c)] * d[r] * d[c]);
    Some(max_eigenvalue(&scaled))
}

/// Largest eigenvalue of a symmetric matrix.
pub fn max_eigenvalue(m: &DMatrix<f64>) -> f64 {
    SymmetricEigen::new(m.clone())
        .eigenvalues
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max)
}

/// Smallest eigenvalue of a symmetric 4×4 matrix.
pub fn min_eigenvalue4(m: &Matrix4<f64>) -> f64 {
    min_eigenvalue(&to_d(m))
}

/// Smallest eigenvalue of a symmetric matrix.
pub fn min_eigenvalue(m: &DMatrix<f64>) -> f64 {
    SymmetricEigen::new(m.clone())
        .eigenvalues
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
}

/// What the independent checks found for one candidate, over all the
/// vehicle models (vertices) it must hold for.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Verification {
    /// K = F·G⁻¹ of the candidate when it is a 1×2 LVDT gain; `None` when
    /// G is singular, an entry is not finite or K has another shape.
    pub gain: Option<OutputFeedbackGain>,
    /// K = F·G⁻¹ of the candidate, m×p; `None` when G is singular or an
    /// entry is not finite.
    #[serde(skip)]
    pub gain_matrix: Option<DMatrix<f64>>,
    /// γ claimed by the candidate, √γ².
    pub gamma: f64,
    /// Smallest eigenvalue of Q (must be > 0).
    pub q_min_eig: f64,
    /// Largest eigenvalue of the LMI matrix, equilibrated to a unit diagonal
    /// (see [`equilibrated_max_eigenvalue`]), worst vertex: must be < 0.
    pub lmi_max_eig: f64,
    /// Largest eigenvalue of the LMI matrix as it stands, in mixed units
    /// (for the record; its sign is below the eigen-solver's resolution).
    pub lmi_max_eig_raw: f64,
    /// Spectral radius of Ad + Bd·K·Cy, worst vertex (must be < 1).
    pub spectral_radius: f64,
    /// H∞ norm from ω to z of the closed loop, worst vertex (must be ≤ γ).
    pub hinf_norm: f64,
    /// Where that peak is, Hz.
    pub hinf_frequency_hz: f64,
    /// Every failed check, in words. Empty means the certificate holds.
    pub failures: Vec<String>,
}

impl Verification {
    /// Whether every check passed.
    pub fn passed(&self) -> bool {
        self.failures.is_empty()
    }
}

/// Relative slack allowed between the independent H∞ figure and γ: the
/// sweep is accurate to far better than this, so a larger excess is a wrong
/// certificate, not numerical noise.
pub const HINF_TOLERANCE: f64 = 1e-6;

/// Checks a candidate against (14) for every model in `vertices` (discrete,
/// at `td_s`). Nothing from the solver but the candidate itself is used.
pub fn verify(
    vertices: &[StateSpace],
    td_s: f64,
    v: &LmiVariables,
    eps: Multipliers,
) -> Verification {
    let plants: Vec<Plant> = vertices.iter().map(Plant::from_state_space).collect();
    verify_plants(&plants, td_s, &v.general(), eps)
}

/// [`verify`] for plants of any size: Q symmetric and > 0, (14) negative
/// definite (equilibrated), the closed loop A + B·K·Cy stable and its H∞
/// norm from all road inputs to all of z at most γ, at every plant.
pub fn verify_plants(
    vertices: &[Plant],
    td_s: f64,
    v: &Variables,
    eps: Multipliers,
) -> Verification {
    let mut failures = Vec::new();
    let shapes_fit = vertices.iter().all(|p| {
        let n = p.states();
        v.q.shape() == (n, n)
            && v.f.shape() == (p.b.ncols(), p.c_y.nrows())
            && v.g.shape() == (p.c_y.nrows(), p.c_y.nrows())
    });
    if !shapes_fit {
        failures.push("the candidate's matrices do not fit the plant's sizes".to_string());
    }
    let all_finite = shapes_fit
        && v.q
            .iter()
            .chain(v.f.iter())
            .chain(v.g.iter())
            .all(|x| x.is_finite())
        && v.gamma_sq.is_finite();
    if shapes_fit && !all_finite {
        failures.push("the candidate has non-finite entries".to_string());
    }
    let gamma = v.gamma_sq.max(0.0).sqrt();
    let q_min_eig = if all_finite {
        let q_sym = (&v.q + v.q.transpose()) * 0.5;
        if (&v.q - &q_sym).abs().max() > 1e-12 * v.q.abs().max().max(f64::MIN_POSITIVE) {
            failures.push("Q is not symmetric".to_string());
        }
        min_eigenvalue(&q_sym)
    } else {
        f64::NAN
    };
    if !(q_min_eig > 0.0) {
        failures.push(format!(
            "Q is not positive definite (smallest eigenvalue {q_min_eig:.3e})"
        ));
    }
    let gain_matrix = if all_finite { v.gain_matrix() } else { None };
    if gain_matrix.is_none() {
        failures.push("G is singular: K = F·G⁻¹ does not exist".to_string());
    }
    let mut lmi_max_eig = f64::NEG_INFINITY;
    let mut lmi_max_eig_raw = f64::NEG_INFINITY;
    let mut radius: f64 = 0.0;
    let mut hinf: f64 = 0.0;
    let mut hinf_frequency_hz = f64::NAN;
    for (index, sys) in vertices.iter().enumerate() {
        let which = if vertices.len() > 1 {
            format!(" at vertex {}", index + 1)
        } else {
            String::new()
        };
        if all_finite {
            let m = plant_lmi_matrix(sys, v, eps);
            lmi_max_eig_raw = lmi_max_eig_raw.max(max_eigenvalue(&m));
            match equilibrated_max_eigenvalue(&m) {
                Some(eig) if eig < 0.0 => lmi_max_eig = lmi_max_eig.max(eig),
                Some(eig) => {
                    lmi_max_eig = lmi_max_eig.max(eig);
                    failures.push(format!(
                        "the LMI matrix of (14) is not negative definite{which} (largest eigenvalue, equilibrated, {eig:.3e})"
                    ));
                }
                None => {
                    lmi_max_eig = f64::INFINITY;
                    failures.push(format!(
                        "the LMI matrix of (14) has a diagonal entry >= 0{which}: not negative definite"
                    ));
                }
            }
        }
        if let Some(k) = &gain_matrix {
            let cl = sys.closed_loop(k);
            let r = spectral_radius_dyn(&cl.a);
            radius = radius.max(r);
            if !(r < 1.0) {
                failures.push(format!(
                    "the closed loop Ad + Bd·K·Cy is not stable{which} (spectral radius {r:.9})"
                ));
            }
            let peak = hinf_norm_dyn(&cl, td_s);
            if peak.norm > hinf || !peak.norm.is_finite() {
                hinf = peak.norm;
                hinf_frequency_hz = peak.frequency_hz;
            }
            if !(peak.norm <= gamma * (1.0 + HINF_TOLERANCE)) {
                failures.push(format!(
                    "the closed-loop H∞ norm{which} is {:.6}, above γ = {gamma:.6}",
                    peak.norm
                ));
            }
        }
    }
    Verification {
        gain: gain_matrix.as_ref().and_then(gain_of),
        gain_matrix,
        gamma,
        q_min_eig,
        lmi_max_eig,
        lmi_max_eig_raw,
        spectral_radius: radius,
        hinf_norm: hinf,
        hinf_frequency_hz,
        failures,
    }
}

/// Closed-loop figures of a bare gain (no LMI certificate): the spectral
/// radius and H∞ norm for the model, as `analyze` and the README report for
/// the paper's K.
pub fn closed_loop_figures(sys: &StateSpace, td_s: f64, k: &OutputFeedbackGain) -> (f64, f64) {
    use crate::model::analysis::{hinf_norm, spectral_radius, Output};
    let cl = sys.closed_loop(k);
    (
        spectral_radius(&cl.a),
        hinf_norm(&cl, td_s, Output::All).norm,
    )
}
