//! Probe spectra (`drape spectrum`, paper §4.2, Figs. 4–5): a probe vertex's
//! displacement split into tangential and normal parts in its initial frame,
//! Hann-windowed and Fourier transformed (rustfft), with the cut-off
//! ν_c = sqrt(M k / m) / 2π of SPEC §5.
//!
//! `record` and `amplitude_spectrum` do no I/O; `write_csv` and
//! `plot_spectrum` write the files the CLI asks for.

use std::path::Path;

use rustfft::{FftPlanner, num_complex::Complex};

use crate::io::plot::{Series, VLine, plot_lines};
use crate::run::session::Session;

/// A probe's displacement time series, sampled every `dt` seconds.
#[derive(Debug, Clone, PartialEq)]
pub struct ProbeSeries {
    pub dt: f64,
    pub d_t1: Vec<f64>,
    pub d_t2: Vec<f64>,
    pub d_n: Vec<f64>,
    /// False when the guard stopped the run early (the series is then short).
    pub stable: bool,
}

/// Steps `session` for `steps` steps, sampling probe `probe` (an index into
/// the scene's probes) after every `every` steps, with the initial sample.
pub fn record(session: &mut Session, probe: usize, steps: u64, every: u64) -> ProbeSeries {
    let every = every.max(1);
    let mut s = ProbeSeries {
        dt: session.world.params().dt * every as f64,
        d_t1: Vec::new(),
        d_t2: Vec::new(),
        d_n: Vec::new(),
        stable: true,
    };
    let push = |session: &Session, s: &mut ProbeSeries| {
        if let Some(p) = session.probe_samples().get(probe) {
            s.d_t1.push(p.d_t1);
            s.d_t2.push(p.d_t2);
            s.d_n.push(p.d_n);
        }
    };
    push(session, &mut s);
    let mut done = 0;
    while done < steps {
        let rep = session.step_n(every.min(steps - done));
        done += rep.steps;
        if !rep.stable || !session.world.check_and_snapshot() {
            s.stable = false;
            break;
        }
        push(session, &mut s);
    }
    s
}

/// One-sided amplitude spectrum of `signal` sampled every `dt` s: the mean is
/// removed, a Hann window applied, and |X_k| scaled by 2 / Σw so a sinusoid of
/// amplitude A on a bin shows as A. Returns (frequencies in Hz, amplitudes).
pub fn amplitude_spectrum(signal: &[f64], dt: f64) -> (Vec<f64>, Vec<f64>) {
    let n = signal.len();
    if n < 2 || dt.is_nan() || dt <= 0.0 {
        return (Vec::new(), Vec::new());
    }
    let mean = signal.iter().sum::<f64>() / n as f64;
    let window: Vec<f64> = (0..n)
        .map(|i| 0.5 - 0.5 * (std::f64::consts::TAU * i as f64 / (n - 1) as f64).cos())
        .collect();
    let wsum: f64 = window.iter().sum();
    let mut buf: Vec<Complex<f64>> = signal
        .iter()
        .zip(&window)
        .map(|(s, w)| Complex::new((s - mean) * w, 0.0))
        .collect();
    FftPlanner::new().plan_fft_forward(n).process(&mut buf);
    let bins = n / 2 + 1;
    let df = 1.0 / (n as f64 * dt);
    let freqs = (0..bins).map(|k| k as f64 * df).collect();
    let amps = buf[..bins].iter().map(|c| 2.0 * c.norm() / wsum).collect();
    (freqs, amps)
}

/// Amplitude of two orthogonal components together: sqrt(|A|² + |B|²).
pub fn combine(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| (x * x + y * y).sqrt()).collect()
}

/// Frequency of the largest amplitude (excluding the DC bin).
pub fn peak_frequency(freqs: &[f64], amps: &[f64]) -> f64 {
    let mut best = (0.0, f64::NEG_INFINITY);
    for (f, a) in freqs.iter().zip(amps).skip(1) {
        if *a > best.1 {
            best = (*f, *a);
        }
    }
    best.0
}

/// The highest frequency whose amplitude exceeds `fraction` of the peak
/// amplitude (DC excluded).
pub fn highest_above(freqs: &[f64], amps: &[f64], fraction: f64) -> f64 {
    let peak = amps.iter().skip(1).cloned().fold(0.0, f64::max);
    freqs
        .iter()
        .zip(amps)
        .skip(1)
        .filter(|(_, a)| **a > fraction * peak)
        .map(|(f, _)| *f)
        .fold(0.0, f64::max)
}

/// Everything `drape spectrum` reports.
#[derive(Debug, Clone, PartialEq)]
pub struct Spectrum {
    pub freqs: Vec<f64>,
    /// Tangential amplitude sqrt(|D_t1|² + |D_t2|²), m.
    pub tangential: Vec<f64>,
    pub normal: Vec<f64>,
    /// ν_c = sqrt(M k / m) / 2π, Hz.
    pub nu_c: f64,
    /// Lanczos ω_max / 2π, Hz.
    pub lanczos_hz: f64,
    pub highest_tangential: f64,
    pub highest_normal: f64,
    pub peak_tangential: f64,
    pub peak_normal: f64,
    /// Frequency resolution, Hz.
    pub df: f64,
    pub samples: usize,
    pub stable: bool,
}

/// Fraction of the peak amplitude above which a frequency counts as carried.
pub const CARRIED: f64 = 0.01;

/// Spectra of a recorded series, with the session's bounds.
pub fn analyse(session: &Session, s: &ProbeSeries) -> Spectrum {
    let (freqs, a1) = amplitude_spectrum(&s.d_t1, s.dt);
    let (_, a2) = amplitude_spectrum(&s.d_t2, s.dt);
    let (_, an) = amplitude_spectrum(&s.d_n, s.dt);
    let tangential = combine(&a1, &a2);
    let w = &session.world;
    Spectrum {
        nu_c: w.omega_bound_sharp() / std::f64::consts::TAU,
        lanczos_hz: w.omega_max() / std::f64::consts::TAU,
        highest_tangential: highest_above(&freqs, &tangential, CARRIED),
        highest_normal: highest_above(&freqs, &an, CARRIED),
        peak_tangential: peak_frequency(&freqs, &tangential),
        peak_normal: peak_frequency(&freqs, &an),
        df: freqs.get(1).copied().unwrap_or(0.0),
        samples: s.d_t1.len(),
        stable: s.stable,
        freqs,
        tangential,
        normal: an,
    }
}

/// Writes `freq_hz,tangential,normal` rows.
pub fn write_csv(path: &Path, s: &Spectrum) -> std::io::Result<()> {
    use std::io::Write;
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(out, "freq_hz,tangential,normal")?;
    for i in 0..s.freqs.len() {
        writeln!(out, "{},{:e},{:e}", s.freqs[i], s.tangential[i], s.normal[i])?;
    }
    out.flush()
}

/// The spectrum PNG: log10 amplitude vs frequency up to 1.5 max(ν_c, ω_max/2π),
/// with ν_c and the Lanczos ω_max/2π as vertical lines.
pub fn plot_spectrum(path: &Path, title: &str, s: &Spectrum) -> Result<(), String> {
    let f_max = 1.5 * s.nu_c.max(s.lanczos_hz);
    let floor = s.tangential.iter().chain(&s.normal).cloned().fold(0.0, f64::max) * 1e-8;
    let line = |a: &[f64]| -> Vec<(f64, f64)> {
        s.freqs
            .iter()
            .zip(a)
            .skip(1)
            .filter(|(f, _)| **f <= f_max)
            .map(|(f, a)| (*f, a.max(floor).log10()))
            .collect()
    };
    plot_lines(
        path,
        (720, 440),
        title,
        "frequency (Hz)",
        "log10 amplitude (m)",
        &[
            Series {
                name: "tangential".into(),
                rgb: (31, 119, 180),
                points: line(&s.tangential),
            },
            Series {
                name: "normal".into(),
                rgb: (214, 39, 40),
                points: line(&s.normal),
            },
        ],
        &[
            VLine {
                name: format!("ν_c = {:.2} Hz", s.nu_c),
                rgb: (0, 0, 0),
                x: s.nu_c,
            },
            VLine {
                name: format!("ω_max/2π = {:.2} Hz", s.lanczos_hz),
                rgb: (44, 160, 44),
                x: s.lanczos_hz,
            },
        ],
    )
}
