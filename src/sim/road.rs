//! Road profiles: the bump of eq. (25), ISO 8608 random roads (classes A–H)
//! and replay of a measured profile.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// Road elevation under the tyre and its time derivative.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RoadSample {
    /// zr: road elevation, m.
    pub elevation_m: f64,
    /// żr: road vertical velocity, m/s (the disturbance ω of model (7)).
    pub rate_mps: f64,
}

/// Anything that gives the road under the tyre as a function of time.
pub trait RoadProfile {
    /// The road under the tyre at time `t_s`, s.
    fn sample(&self, t_s: f64) -> RoadSample;
}

/// The bump of eq. (25): `zr = H/2·(1 − cos(2π·V·t/L))` for `0 ≤ t − t0 ≤ L/V`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bump {
    /// H: bump height, m.
    pub height_m: f64,
    /// L: bump length, m.
    pub length_m: f64,
    /// V: vehicle speed, m/s.
    pub speed_mps: f64,
    /// When the tyre reaches the bump (the paper does not state it).
    pub start_time_s: f64,
}

impl RoadProfile for Bump {
    #[inline]
    fn sample(&self, t_s: f64) -> RoadSample {
        let tau = t_s - self.start_time_s;
        if tau < 0.0 || tau > self.length_m / self.speed_mps {
            return RoadSample::default();
        }
        let omega = 2.0 * std::f64::consts::PI * self.speed_mps / self.length_m;
        RoadSample {
            elevation_m: 0.5 * self.height_m * (1.0 - (omega * tau).cos()),
            rate_mps: 0.5 * self.height_m * omega * (omega * tau).sin(),
        }
    }
}

/// A profile sampled in time, linearly interpolated (so its rate is piecewise
/// constant); flat at the first/last elevation outside its range.
#[derive(Debug, Clone, PartialEq)]
pub struct SampledRoad {
    times_s: Vec<f64>,
    elevations_m: Vec<f64>,
    /// Set when the samples are equally spaced: then lookup is O(1).
    uniform_step_s: Option<f64>,
}

/// A road file or generated profile that cannot be used.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RoadError {
    /// A road CSV file that cannot be read.
    #[error("{path}:{line}: {reason}")]
    Csv {
        /// The file.
        path: String,
        /// 1-based line; 0 when the error is about the file as a whole.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// Parameters or samples that do not make a road.
    #[error("{0}")]
    Invalid(String),
}

impl SampledRoad {
    /// A profile from samples `(t, zr)` (s, m): at least two, with strictly
    /// increasing time.
    pub fn new(times_s: Vec<f64>, elevations_m: Vec<f64>) -> Result<Self, RoadError> {
        if times_s.len() != elevations_m.len() || times_s.len() < 2 {
            return Err(RoadError::Invalid(
                "a sampled road needs at least two (t, zr) pairs".into(),
            ));
        }
        for w in times_s.windows(2) {
            if !(w[1] > w[0]) {
                return Err(RoadError::Invalid(format!(
                    "time must increase strictly ({} then {})",
                    w[0], w[1]
                )));
            }
        }
        let step = times_s[1] - times_s[0];
        let uniform = times_s
            .windows(2)
            .all(|w| ((w[1] - w[0]) - step).abs() <= 1e-9 * step.max(1.0));
        Ok(SampledRoad {
            times_s,
            elevations_m,
            uniform_step_s: uniform.then_some(step),
        })
    }

    /// Time spanned by the samples, s.
    pub fn duration_s(&self) -> f64 {
        self.times_s[self.times_s.len() - 1] - self.times_s[0]
    }

    /// Replays a measured profile from CSV with columns `t, zr` (s, m); a
    /// header line is allowed; `#` starts a comment.
    pub fn from_csv(path: &Path) -> Result<Self, RoadError> {
        let name = path.display().to_string();
        let text = crate::files::read_bounded_lines(
            path,
            crate::files::MAX_DATA_FILE_BYTES,
            crate::files::MAX_DATA_LINE_BYTES,
        )
        .map_err(|e| RoadError::Csv {
            path: name.clone(),
            line: 0,
            reason: format!("cannot read: {e}"),
        })?;
        let mut times = Vec::new();
        let mut heights = Vec::new();
        for (index, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            let parsed: Option<Vec<f64>> = fields.iter().map(|f| f.parse::<f64>().ok()).collect();
            match parsed {
                Some(v) if v.len() == 2 && v.iter().all(|x| x.is_finite()) => {
                    if let Some(&last) = times.last() {
                        if !(v[0] > last) {
                            return Err(RoadError::Csv {
                                path: name,
                                line: index + 1,
                                reason: format!(
                                    "time {} does not increase (previous {last})",
                                    v[0]
                                ),
                            });
                        }
                    }
                    times.push(v[0]);
                    heights.push(v[1]);
                }
                _ if times.is_empty() && fields.len() == 2 => continue, // header
                _ => {
                    return Err(RoadError::Csv {
                        path: name,
                        line: index + 1,
                        reason: format!("expected two finite numbers `t, zr`, got `{line}`"),
                    })
                }
            }
        }
        SampledRoad::new(times, heights).map_err(|e| RoadError::Csv {
            path: name,
            line: 0,
            reason: e.to_string(),
        })
    }
}

impl RoadProfile for SampledRoad {
    #[inline]
    fn sample(&self, t_s: f64) -> RoadSample {
        let n = self.times_s.len();
        let t0 = self.times_s[0];
        if t_s <= t0 {
            return RoadSample {
                elevation_m: self.elevations_m[0],
                rate_mps: 0.0,
            };
        }
        if t_s >= self.times_s[n - 1] {
            return RoadSample {
                elevation_m: self.elevations_m[n - 1],
                rate_mps: 0.0,
            };
        }
        let i = match self.uniform_step_s {
            Some(step) => (((t_s - t0) / step) as usize).min(n - 2),
            None => self
                .times_s
                .partition_point(|&t| t <= t_s)
                .saturating_sub(1)
                .min(n - 2),
        };
        let (ta, tb) = (self.times_s[i], self.times_s[i + 1]);
        let (za, zb) = (self.elevations_m[i], self.elevations_m[i + 1]);
        let slope = (zb - za) / (tb - ta);
        RoadSample {
            elevation_m: za + slope * (t_s - ta),
            rate_mps: slope,
        }
    }
}

/// ISO 8608 road roughness class A (best) … H (worst).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Iso8608Class {
    /// Gd(n0) = 16·10⁻⁶ m³.
    A,
    /// Gd(n0) = 64·10⁻⁶ m³.
    B,
    /// Gd(n0) = 256·10⁻⁶ m³.
    C,
    /// Gd(n0) = 1 024·10⁻⁶ m³.
    D,
    /// Gd(n0) = 4 096·10⁻⁶ m³.
    E,
    /// Gd(n0) = 16 384·10⁻⁶ m³.
    F,
    /// Gd(n0) = 65 536·10⁻⁶ m³.
    G,
    /// Gd(n0) = 262 144·10⁻⁶ m³.
    H,
}

impl Iso8608Class {
    /// The class of a letter `A`…`H`, case-insensitive, surrounding spaces
    /// ignored; `None` for anything else.
    pub fn parse(text: &str) -> Option<Self> {
        use Iso8608Class::*;
        Some(match text.trim().to_ascii_uppercase().as_str() {
            "A" => A,
            "B" => B,
            "C" => C,
            "D" => D,
            "E" => E,
            "F" => F,
            "G" => G,
            "H" => H,
            _ => return None,
        })
    }

    /// Gd(n0) at n0 = 0.1 cycles/m, m³: the geometric mean of the class band
    /// (ISO 8608 Table 1): A = 16·10⁻⁶, each class ×4.
    pub fn reference_psd_m3(self) -> f64 {
        16e-6 * 4f64.powi(self as i32)
    }
}

/// Parameters of an ISO 8608 random profile.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Iso8608 {
    /// Roughness class.
    pub class: Iso8608Class,
    /// Vehicle speed, m/s: turns distance into time, x = V·t.
    pub speed_mps: f64,
    /// Time the profile must cover, s (it is generated 1 m longer than V·duration).
    pub duration_s: f64,
    /// Seed of the phase stream: the same seed gives the same road.
    pub seed: u64,
}

/// Spatial frequency band of the synthesis, cycles/m: ISO 8608's
/// classification band 0.011 … 2.83 cycles/m (wavelengths 91 m … 0.35 m).
pub const ISO8608_BAND_CYCLES_PER_M: (f64, f64) = (0.011, 2.83);
/// Spatial sample spacing of the generated profile, m.
pub const ISO8608_SPACING_M: f64 = 0.01;

impl Iso8608 {
    /// Generates the profile by the harmonic-superposition method (ISO 8608
    /// Annex; Cebon 1999): `zr(x) = Σ √(2·Gd(nᵢ)·Δn)·cos(2π·nᵢ·x + φᵢ)` with
    /// `Gd(n) = Gd(n0)·(n/n0)⁻²`, φᵢ uniform in [0, 2π) from a seeded ChaCha8
    /// stream (the same seed gives the same road on every machine), nᵢ on the
    /// FFT grid Δn = 1/(N·dx) inside the band. It is evaluated with one
    /// inverse FFT on a 1 cm grid and then turned into time with x = V·t.
    pub fn generate(&self) -> Result<SampledRoad, RoadError> {
        if !(self.speed_mps > 0.0) || !(self.duration_s > 0.0) {
            return Err(RoadError::Invalid(
                "ISO 8608 road needs speed > 0 and duration > 0".into(),
            ));
        }
        use rustfft::{num_complex::Complex, FftPlanner};
        let length_m = self.speed_mps * self.duration_s + 1.0;
        let dx = ISO8608_SPACING_M;
        // At least two full periods of the longest wavelength, so the band's
        // low end lands on the grid.
        let needed = (length_m / dx).max(2.0 / (ISO8608_BAND_CYCLES_PER_M.0 * dx)) as usize;
        let n = needed.next_power_of_two();
        let dn = 1.0 / (n as f64 * dx);
        let n0 = 0.1;
        let gd0 = self.class.reference_psd_m3();
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut spectrum = vec![Complex::new(0.0, 0.0); n];
        for (k, bin) in spectrum.iter_mut().enumerate().take(n / 2).skip(1) {
            let freq = k as f64 * dn;
            let phase: f64 = rng.gen::<f64>() * std::f64::consts::TAU;
            if freq < ISO8608_BAND_CYCLES_PER_M.0 || freq > ISO8608_BAND_CYCLES_PER_M.1 {
                continue;
            }
            let amplitude = (2.0 * gd0 * (freq / n0).powi(-2) * dn).sqrt();
            *bin = Complex::from_polar(amplitude, phase);
        }
        FftPlanner::new().plan_fft_inverse(n).process(&mut spectrum);
        // Σ A·cos(2π k i/N + φ) = Re(inverse DFT without 1/N).
        let samples = (length_m / dx).ceil() as usize + 1;
        let times: Vec<f64> = (0..samples)
            .map(|i| i as f64 * dx / self.speed_mps)
            .collect();
        let heights: Vec<f64> = spectrum.iter().take(samples).map(|c| c.re).collect();
        SampledRoad::new(times, heights)
    }
}

/// Any of the supported profiles, for tools that pick one at run time.
#[derive(Debug, Clone, PartialEq)]
pub enum Road {
    /// The bump of eq. (25).
    Bump(Bump),
    /// A sampled profile (ISO 8608 or a CSV file).
    Sampled(SampledRoad),
}

impl RoadProfile for Road {
    #[inline]
    fn sample(&self, t_s: f64) -> RoadSample {
        match self {
            Road::Bump(b) => b.sample(t_s),
            Road::Sampled(s) => s.sample(t_s),
        }
    }
}

// ---------------------------------------------------------------------------
// Two road tracks
// ---------------------------------------------------------------------------
//
// The two-track random road
//
// [`RoadTracks::iso8608`]: the left track is exactly the single-track
// [`Iso8608`] profile (same seed, same phase stream, same inverse FFT). The
// right track has, bin by bin, `Z_R = A·(γ·e^{iφ_L} + √(1−γ²)·e^{iφ_R})`
// with `φ_R` from an independent ChaCha8 stream (stream 1 of the same seed):
// both tracks have the ISO 8608 PSD and their cross-spectrum is `γ(n)·Gd(n)`.
// The coherence `γ(n)` is that of an **isotropic** road surface (the
// isotropy hypothesis of K. M. A. Kamash and J. D. Robson, "The application
// of isotropy in road surface modelling", J. Sound Vib. 57(1), 89–100,
// 1978). For the ISO 8608 slope w = 2 the 2-D spectrum of an isotropic
// surface is ∝ κ⁻³ and the cross-spectrum of two parallel lines a distance B
// apart, divided by the line spectrum, is in closed form
// `γ(n) = x·K1(x)`, `x = 2π·n·B`, with K1 the modified Bessel function of the
// second kind (from `∫cos(2πmB)(n²+m²)^(-3/2)dm = 2(2πB/n)K1(2πnB)`). It is
// real (the cross-spectrum of an isotropic surface has no phase), 1 at long
// wavelengths and falls off above n ≈ 1/B. P. Kropáč and P. Múčka ("Model
// of coherence function of road unevenness in parallel tracks for vehicle
// simulation", Vehicle System Dynamics) compare this isotropic model with
// measured coherence of 3492 road records and find empirical fits
// (Ammon–Bormann) closer; isotropy is kept here because it is parameter-free.

/// Which track(s) an obstacle lies on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The left track only.
    Left,
    /// The right track only.
    Right,
    /// Both tracks.
    Both,
}

/// A pothole: the mirror image of the eq. (25) bump, a smooth (C¹) dip
/// `zr = −D/2·(1 − cos(2π·V·τ/L))` for `0 ≤ τ = t − t0 ≤ L/V`, deepest (−D)
/// in the middle. The tyre is a point follower: it does not bridge the hole,
/// so short deep holes are harsher here than on a real tyre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pothole {
    /// D: pothole depth, m (positive; the road dips by up to D).
    pub depth_m: f64,
    /// L: pothole length, m.
    pub length_m: f64,
    /// V: vehicle speed, m/s.
    pub speed_mps: f64,
    /// t0: when the front tyre reaches the pothole, s.
    pub start_time_s: f64,
}

impl RoadProfile for Pothole {
    #[inline]
    fn sample(&self, t_s: f64) -> RoadSample {
        let bump = Bump {
            height_m: self.depth_m,
            length_m: self.length_m,
            speed_mps: self.speed_mps,
            start_time_s: self.start_time_s,
        }
        .sample(t_s);
        RoadSample {
            elevation_m: -bump.elevation_m,
            rate_mps: -bump.rate_mps,
        }
    }
}

impl Side {
    /// The name the command line uses: `left`, `right`, `both`.
    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
            Side::Both => "both",
        }
    }
}

/// The profile under one track, as a function of time at the front wheel.
#[derive(Debug, Clone, PartialEq)]
pub enum Track {
    /// Flat road (zero elevation).
    Flat,
    /// The bump of eq. (25).
    Bump(Bump),
    /// A pothole.
    Pothole(Pothole),
    /// A sampled profile (e.g. ISO 8608 or a CSV road).
    Sampled(SampledRoad),
}

impl RoadProfile for Track {
    #[inline]
    fn sample(&self, t_s: f64) -> RoadSample {
        match self {
            Track::Flat => RoadSample::default(),
            Track::Bump(b) => b.sample(t_s),
            Track::Pothole(p) => p.sample(t_s),
            Track::Sampled(s) => s.sample(t_s),
        }
    }
}

/// Left and right road tracks. `left`/`right` give the road under the
/// *front* wheels; the rear wheel of each side meets the same road
/// `rear_delay_s = (a + b)/V` later: its input at `t` is the front's at
/// `t − (a+b)/V`, exactly (the same profile evaluated at that time).
#[derive(Debug, Clone, PartialEq)]
pub struct RoadTracks {
    /// Road under the front-left wheel (the rear-left follows it).
    pub left: Track,
    /// Road under the front-right wheel (the rear-right follows it).
    pub right: Track,
    /// Delay of the rear wheels behind the front ones, s.
    pub rear_delay_s: f64,
}

impl RoadTracks {
    /// Two tracks, the rear delay `wheelbase_m / speed_mps`.
    pub fn new(left: Track, right: Track, wheelbase_m: f64, speed_mps: f64) -> Self {
        RoadTracks {
            left,
            right,
            rear_delay_s: wheelbase_m / speed_mps,
        }
    }

    /// A flat road (both tracks at zero).
    pub fn flat() -> Self {
        RoadTracks {
            left: Track::Flat,
            right: Track::Flat,
            rear_delay_s: 0.0,
        }
    }

    /// The bump of eq. (25) on one or both tracks (front wheels reach it at
    /// `bump.start_time_s`, speed `bump.speed_mps`).
    pub fn bump(bump: Bump, side: Side, wheelbase_m: f64) -> Self {
        Self::obstacle(Track::Bump(bump), side, wheelbase_m, bump.speed_mps)
    }

    /// A pothole under one or both tracks.
    pub fn pothole(pothole: Pothole, side: Side, wheelbase_m: f64) -> Self {
        Self::obstacle(
            Track::Pothole(pothole),
            side,
            wheelbase_m,
            pothole.speed_mps,
        )
    }

    fn obstacle(track: Track, side: Side, wheelbase_m: f64, speed_mps: f64) -> Self {
        let (left, right) = match side {
            Side::Left => (track, Track::Flat),
            Side::Right => (Track::Flat, track),
            Side::Both => (track.clone(), track),
        };
        Self::new(left, right, wheelbase_m, speed_mps)
    }

    /// ISO 8608 random road on two parallel tracks `track_width_m` apart,
    /// with the isotropic left/right coherence of the module documentation.
    /// The left track's elevations are those of `spec.generate()` (for the
    /// same FFT length); deterministic for a given seed.
    pub fn iso8608(
        spec: &Iso8608,
        track_width_m: f64,
        wheelbase_m: f64,
    ) -> Result<Self, RoadError> {
        if !(spec.speed_mps > 0.0) || !(spec.duration_s > 0.0) {
            return Err(RoadError::Invalid(
                "ISO 8608 road needs speed > 0 and duration > 0".into(),
            ));
        }
        if !(track_width_m > 0.0) || !(wheelbase_m >= 0.0) {
            return Err(RoadError::Invalid(
                "two-track road needs a track width > 0 and a wheelbase >= 0".into(),
            ));
        }
        let delay = wheelbase_m / spec.speed_mps;
        // The rear wheels start a wheelbase behind the front ones: the tracks
        // begin there (time −delay at the front wheel).
        let length_m = spec.speed_mps * spec.duration_s + wheelbase_m + 1.0;
        let (left, right) = iso8608_two_track_heights(spec, length_m, track_width_m);
        let dx = ISO8608_SPACING_M;
        let times: Vec<f64> = (0..left.len())
            .map(|i| i as f64 * dx / spec.speed_mps - delay)
            .collect();
        Ok(RoadTracks {
            left: Track::Sampled(SampledRoad::new(times.clone(), left)?),
            right: Track::Sampled(SampledRoad::new(times, right)?),
            rear_delay_s: delay,
        })
    }

    /// Road under each corner at `t_s`, corner order FL, FR, RL, RR.
    #[inline]
    pub fn corners(&self, t_s: f64) -> [RoadSample; 4] {
        let rear_t = t_s - self.rear_delay_s;
        [
            self.left.sample(t_s),
            self.right.sample(t_s),
            self.left.sample(rear_t),
            self.right.sample(rear_t),
        ]
    }
}

/// Coherence of an isotropic road with ISO 8608 slope w = 2 between two
/// tracks `track_width_m` apart: `γ(n) = x·K1(x)`, `x = 2π·n·B`.
pub fn isotropic_coherence(freq_cycles_per_m: f64, track_width_m: f64) -> f64 {
    let x = std::f64::consts::TAU * freq_cycles_per_m.abs() * track_width_m;
    x_bessel_k1(x)
}

/// `x·K1(x)` for `x ≥ 0` (1 at 0), from `K1(x) = ∫₀^∞ e^{−x·cosh t}·cosh t dt`
/// by the trapezoidal rule, which converges geometrically for this analytic,
/// doubly-exponentially decaying integrand (error < 1e-12 for the step used).
pub fn x_bessel_k1(x: f64) -> f64 {
    if !(x > 0.0) {
        return 1.0;
    }
    if x > 700.0 {
        return 0.0;
    }
    // Beyond t_max the integrand is below e^{-60}·cosh(t) ≪ K1(x).
    let t_max = (1.0 + 60.0 / x).acosh();
    let h = 0.01;
    let steps = (t_max / h).ceil() as usize;
    let h = t_max / steps as f64;
    let f = |t: f64| (-x * t.cosh()).exp() * t.cosh();
    let mut sum = 0.5 * (f(0.0) + f(t_max));
    for k in 1..steps {
        sum += f(k as f64 * h);
    }
    x * sum * h
}

/// Left and right elevations on the ISO 8608 1 cm grid, `length_m` long.
fn iso8608_two_track_heights(
    spec: &Iso8608,
    length_m: f64,
    track_width_m: f64,
) -> (Vec<f64>, Vec<f64>) {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rustfft::{num_complex::Complex, FftPlanner};
    let dx = ISO8608_SPACING_M;
    // Grid as in `Iso8608::generate`: at least two periods of the longest
    // wavelength.
    let needed = (length_m / dx).max(2.0 / (ISO8608_BAND_CYCLES_PER_M.0 * dx)) as usize;
    let n = needed.next_power_of_two();
    let dn = 1.0 / (n as f64 * dx);
    let n0 = 0.1;
    let gd0 = spec.class.reference_psd_m3();
    // The left phases are the single-track generator's stream; the right
    // track's independent part has its own stream of the same seed.
    let mut rng_left = ChaCha8Rng::seed_from_u64(spec.seed);
    let mut rng_right = ChaCha8Rng::seed_from_u64(spec.seed);
    rng_right.set_stream(1);
    let mut left = vec![Complex::new(0.0, 0.0); n];
    let mut right = vec![Complex::new(0.0, 0.0); n];
    for k in 1..n / 2 {
        let freq = k as f64 * dn;
        let phase_left: f64 = rng_left.gen::<f64>() * std::f64::consts::TAU;
        let phase_right: f64 = rng_right.gen::<f64>() * std::f64::consts::TAU;
        if freq < ISO8608_BAND_CYCLES_PER_M.0 || freq > ISO8608_BAND_CYCLES_PER_M.1 {
            continue;
        }
        let amplitude = (2.0 * gd0 * (freq / n0).powi(-2) * dn).sqrt();
        let gamma = isotropic_coherence(freq, track_width_m).clamp(0.0, 1.0);
        left[k] = Complex::from_polar(amplitude, phase_left);
        right[k] = Complex::from_polar(amplitude * gamma, phase_left)
            + Complex::from_polar(amplitude * (1.0 - gamma * gamma).sqrt(), phase_right);
    }
    let fft = FftPlanner::new().plan_fft_inverse(n);
    fft.process(&mut left);
    fft.process(&mut right);
    let samples = ((length_m / dx).ceil() as usize + 1).min(n);
    (
        left.iter().take(samples).map(|c| c.re).collect(),
        right.iter().take(samples).map(|c| c.re).collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bump_shape_and_rate() {
        let b = Bump {
            height_m: 0.06,
            length_m: 5.0,
            speed_mps: 5.0,
            start_time_s: 0.5,
        };
        assert_eq!(b.sample(0.4), RoadSample::default());
        assert!((b.sample(1.0).elevation_m - 0.06).abs() < 1e-12); // top at half length
        assert_eq!(b.sample(1.6), RoadSample::default());
        let h = 1e-6;
        let numeric = (b.sample(0.8 + h).elevation_m - b.sample(0.8 - h).elevation_m) / (2.0 * h);
        assert!((numeric - b.sample(0.8).rate_mps).abs() < 1e-6);
    }

    #[test]
    fn iso_profile_is_reproducible_and_has_the_class_roughness() {
        let spec = Iso8608 {
            class: Iso8608Class::A,
            speed_mps: 80.0 / 3.6,
            duration_s: 20.0,
            seed: 7,
        };
        let a = spec.generate().unwrap();
        assert_eq!(a, spec.generate().unwrap());
        assert_ne!(a, Iso8608 { seed: 8, ..spec }.generate().unwrap());
        // Variance of the profile = ∫ Gd(n) dn over the band.
        let gd0 = Iso8608Class::A.reference_psd_m3();
        let (n1, n2) = ISO8608_BAND_CYCLES_PER_M;
        let expected = gd0 * 0.01 * (1.0 / n1 - 1.0 / n2);
        let mean = a.elevations_m.iter().sum::<f64>() / a.elevations_m.len() as f64;
        let var = a
            .elevations_m
            .iter()
            .map(|z| (z - mean).powi(2))
            .sum::<f64>()
            / a.elevations_m.len() as f64;
        assert!(
            var > 0.3 * expected && var < 2.0 * expected,
            "var {var:e} expected {expected:e}"
        );
        // Class B is four times rougher in PSD: twice in RMS.
        assert!((Iso8608Class::B.reference_psd_m3() / gd0 - 4.0).abs() < 1e-12);
    }

    #[test]
    fn sampled_road_interpolates_and_rejects_bad_csv() {
        let r = SampledRoad::new(vec![0.0, 1.0, 3.0], vec![0.0, 0.1, 0.3]).unwrap();
        assert!((r.sample(0.5).elevation_m - 0.05).abs() < 1e-12);
        assert!((r.sample(2.0).rate_mps - 0.1).abs() < 1e-12);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("road.csv");
        std::fs::write(&p, "t,zr\n0,0\n0.1,0.01\n0.1,0.02\n").unwrap();
        match SampledRoad::from_csv(&p) {
            Err(RoadError::Csv { line, .. }) => assert_eq!(line, 4),
            other => panic!("{other:?}"),
        }
        std::fs::write(&p, "t,zr\n0,0\n0.1,0.01\n0.2,0.02\n").unwrap();
        assert_eq!(SampledRoad::from_csv(&p).unwrap().duration_s(), 0.2);
    }
}
