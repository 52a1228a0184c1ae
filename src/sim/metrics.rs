//! Performance metrics of a simulated or observed run: RMS and peak values,
//! Welch PSD of body acceleration, ISO 2631-1 Wk-weighted RMS acceleration.

use rustfft::{num_complex::Complex, FftPlanner};
use serde::{Deserialize, Serialize};

/// The metrics object printed by `damper-lab sim --json` and `damper-plant --json`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Metrics {
    /// RMS body acceleration, m/s².
    pub rms_accel: f64,
    /// RMS suspension deflection, m.
    pub rms_deflection: f64,
    /// max |zs − zu|, m (must stay below zmax).
    pub max_deflection: f64,
    /// max |NDTL| (must stay below 1).
    pub max_ndtl: f64,
    /// Peak of the Welch PSD of body acceleration, (m/s²)²/Hz.
    pub peak_psd_accel: f64,
    /// Frequency of that peak, Hz.
    pub peak_psd_freq_hz: f64,
    /// ISO 2631-1 Wk-weighted RMS body acceleration, m/s².
    pub wk_rms_accel: f64,
}

impl Metrics {
    /// Metrics of signals sampled at `sample_rate_hz`.
    pub fn compute(
        body_accel: &[f64],
        deflection: &[f64],
        ndtl: &[f64],
        sample_rate_hz: f64,
    ) -> Self {
        let (freqs, psd) = welch_psd(body_accel, sample_rate_hz);
        let (peak_index, peak) =
            psd.iter().copied().enumerate().fold(
                (0, 0.0),
                |best, (i, p)| if p > best.1 { (i, p) } else { best },
            );
        Metrics {
            rms_accel: rms(body_accel),
            rms_deflection: rms(deflection),
            max_deflection: max_abs(deflection),
            max_ndtl: max_abs(ndtl),
            peak_psd_accel: peak,
            peak_psd_freq_hz: freqs.get(peak_index).copied().unwrap_or(0.0),
            wk_rms_accel: wk_weighted_rms(body_accel, sample_rate_hz),
        }
    }
}

/// Root mean square of `x` (0 for an empty slice).
pub fn rms(x: &[f64]) -> f64 {
    if x.is_empty() {
        return 0.0;
    }
    (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt()
}

/// Largest |x| (0 for an empty slice).
pub fn max_abs(x: &[f64]) -> f64 {
    x.iter().fold(0.0, |m, v| m.max(v.abs()))
}

/// One-sided Welch PSD with the defaults of MATLAB's `pwelch` (the paper's
/// tool): eight segments with 50 % overlap, Hamming window, FFT length the
/// next power of two ≥ the segment (at least 256), density scaling.
/// Returns (frequencies Hz, PSD units²/Hz).
pub fn welch_psd(x: &[f64], sample_rate_hz: f64) -> (Vec<f64>, Vec<f64>) {
    let n = x.len();
    if n < 16 {
        return (vec![], vec![]);
    }
    let segment = ((n as f64) / 4.5).floor() as usize; // 8 segments at 50 % overlap
    let step = segment / 2;
    let nfft = segment.next_power_of_two().max(256);
    let window: Vec<f64> = (0..segment)
        .map(|i| 0.54 - 0.46 * (std::f64::consts::TAU * i as f64 / (segment - 1) as f64).cos())
        .collect();
    let window_power: f64 = window.iter().map(|w| w * w).sum();
    let fft = FftPlanner::new().plan_fft_forward(nfft);
    let bins = nfft / 2 + 1;
    let mut acc = vec![0.0; bins];
    let mut count = 0;
    let mut buf = vec![Complex::new(0.0, 0.0); nfft];
    let mut start = 0;
    while start + segment <= n {
        buf.iter_mut().for_each(|c| *c = Complex::new(0.0, 0.0));
        for i in 0..segment {
            buf[i].re = x[start + i] * window[i];
        }
        fft.process(&mut buf);
        for k in 0..bins {
            acc[k] += buf[k].norm_sqr();
        }
        count += 1;
        start += step;
    }
    let scale = 1.0 / (sample_rate_hz * window_power * count as f64);
    let psd: Vec<f64> = acc
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let one_sided = if k == 0 || (k == bins - 1 && nfft % 2 == 0) {
                1.0
            } else {
                2.0
            };
            p * scale * one_sided
        })
        .collect();
    let freqs = (0..bins)
        .map(|k| k as f64 * sample_rate_hz / nfft as f64)
        .collect();
    (freqs, psd)
}

/// One second-order section of a weighting filter in s (rad/s):
/// `(b2·s² + b1·s + b0) / (s² + (ω/Q)·s + ω²)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Section {
    /// Numerator coefficients `[b2, b1, b0]`.
    pub numerator: [f64; 3],
    /// Natural frequency ω of the denominator, rad/s.
    pub omega_rad_s: f64,
    /// Quality factor Q of the denominator.
    pub quality: f64,
}

impl Section {
    /// The section's complex gain at `s`.
    pub fn at(&self, s: Complex<f64>) -> Complex<f64> {
        let [b2, b1, b0] = self.numerator;
        let w = self.omega_rad_s;
        (s * s * b2 + s * b1 + b0) / (s * s + s * (w / self.quality) + w * w)
    }
}

/// ISO 2631-1:1997 Annex A, Wk for vertical whole-body vibration, as four
/// second-order sections: band limiting (0.4 Hz high-pass, 100 Hz
/// low-pass, Q = 1/√2), acceleration–velocity transition (f3 = f4 =
/// 12.5 Hz, Q4 = 0.63) and upward step (f5 = 2.37 Hz, Q5 = 0.91,
/// f6 = 3.35 Hz, Q6 = 0.91). The low-pass is the second.
pub fn wk_sections() -> [Section; 4] {
    let w = |f: f64| std::f64::consts::TAU * f;
    let (w1, w2, w3, w4, w5, w6) = (w(0.4), w(100.0), w(12.5), w(12.5), w(2.37), w(3.35));
    let q1 = std::f64::consts::FRAC_1_SQRT_2;
    let (q4, q5, q6) = (0.63, 0.91, 0.91);
    [
        Section {
            numerator: [1.0, 0.0, 0.0],
            omega_rad_s: w1,
            quality: q1,
        },
        Section {
            numerator: [0.0, 0.0, w2 * w2],
            omega_rad_s: w2,
            quality: q1,
        },
        // (1 + s/ω3)/(1 + s/(Q4·ω4) + s²/ω4²), times ω4²/ω4².
        Section {
            numerator: [0.0, w4 * w4 / w3, w4 * w4],
            omega_rad_s: w4,
            quality: q4,
        },
        // Steps from (f5/f6)² ≈ 0.5 below 2 Hz up to 1 above 4 Hz.
        Section {
            numerator: [1.0, w5 / q5, w5 * w5],
            omega_rad_s: w6,
            quality: q6,
        },
    ]
}

/// |Wk(f)|: the product of [`wk_sections`] at s = j·2π·f.
pub fn wk_weight(freq_hz: f64) -> f64 {
    if freq_hz <= 0.0 {
        return 0.0;
    }
    let s = Complex::new(0.0, std::f64::consts::TAU * freq_hz);
    wk_sections()
        .iter()
        .fold(Complex::new(1.0, 0.0), |acc, sec| acc * sec.at(s))
        .norm()
}

/// Wk-weighted RMS over the whole record, computed in the frequency domain
/// (Parseval): the record's DFT multiplied by |Wk|.
pub fn wk_weighted_rms(x: &[f64], sample_rate_hz: f64) -> f64 {
    let n = x.len();
    if n == 0 {
        return 0.0;
    }
    let mut buf: Vec<Complex<f64>> = x.iter().map(|&v| Complex::new(v, 0.0)).collect();
    FftPlanner::new().plan_fft_forward(n).process(&mut buf);
    let mut energy = 0.0;
    for (k, c) in buf.iter().enumerate() {
        let bin = if k <= n / 2 { k } else { n - k };
        let f = bin as f64 * sample_rate_hz / n as f64;
        energy += c.norm_sqr() * wk_weight(f).powi(2);
    }
    (energy / (n as f64 * n as f64)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn welch_of_a_sine_peaks_at_its_frequency_with_its_power() {
        let fs = 1000.0;
        let x: Vec<f64> = (0..20_000)
            .map(|i| 2.0 * (std::f64::consts::TAU * 5.0 * i as f64 / fs).sin())
            .collect();
        let (f, p) = welch_psd(&x, fs);
        let (k, _) = p
            .iter()
            .enumerate()
            .fold((0, 0.0), |b, (i, &v)| if v > b.1 { (i, v) } else { b });
        assert!((f[k] - 5.0).abs() < 0.3, "peak at {}", f[k]);
        // Integral of the PSD = variance = A²/2 = 2.
        let df = f[1] - f[0];
        let total: f64 = p.iter().sum::<f64>() * df;
        assert!((total - 2.0).abs() < 0.05, "{total}");
    }

    #[test]
    fn wk_weight_matches_iso_2631_table_values() {
        // ISO 2631-1 Table 3 (Wk, factor × 1000 at the one-third-octave centres).
        for (f, w) in [
            (1.0, 0.482),
            (4.0, 0.967),
            (6.3, 1.054),
            (8.0, 1.036),
            (16.0, 0.768),
            (31.5, 0.405),
        ] {
            let got = wk_weight(f);
            assert!((got - w).abs() / w < 0.03, "Wk({f}) = {got}, table {w}");
        }
    }

    #[test]
    fn wk_rms_of_an_8_hz_sine() {
        let fs = 1000.0;
        let x: Vec<f64> = (0..10_000)
            .map(|i| (std::f64::consts::TAU * 8.0 * i as f64 / fs).sin())
            .collect();
        let expected = wk_weight(8.0) / 2f64.sqrt();
        assert!((wk_weighted_rms(&x, fs) - expected).abs() < 1e-3);
    }
}
