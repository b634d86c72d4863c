//! Probe spectra (`drape spectrum`, paper §4.2, Figs. 4–5): a probe vertex's
//! displacement split into tangential and normal parts in its initial frame,
//! Hann-windowed and Fourier transformed (rustfft), with the cut-off
//! ν_c = sqrt(M k / m) / 2π of SPEC §5; plus the small line-plot helper the
//! CLI uses for its PNGs (plotters, bitmap backend).
//!
//! `record` and `amplitude_spectrum` do no I/O; `write_csv` and `plot_lines`
//! write the files the CLI asks for.

use std::path::Path;

use rustfft::{FftPlanner, num_complex::Complex};

use crate::session::Session;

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
        dt: session.world.params.dt * every as f64,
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

/// A named polyline of a plot; colours are RGB.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    pub rgb: (u8, u8, u8),
    pub points: Vec<(f64, f64)>,
}

/// A vertical marker line at `x`.
#[derive(Debug, Clone, PartialEq)]
pub struct VLine {
    pub name: String,
    pub rgb: (u8, u8, u8),
    pub x: f64,
}

/// The TTF used for plot text (Debian `fonts-dejavu-core`). Without it the
/// plots are drawn without any text.
pub const FONT_PATH: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

fn font_available() -> bool {
    static FONT: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *FONT.get_or_init(|| match std::fs::read(FONT_PATH) {
        Ok(bytes) => {
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, bytes).is_ok()
        }
        Err(_) => false,
    })
}

/// Draws `series` as lines (non-finite points dropped) with vertical markers
/// into a PNG of `size` pixels. Axes are linear in the values given; pass
/// log10 values for a log plot and say so in the labels.
pub fn plot_lines(
    path: &Path,
    size: (u32, u32),
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    vlines: &[VLine],
) -> Result<(), String> {
    use plotters::prelude::*;
    let pts = || {
        series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|p| p.0.is_finite() && p.1.is_finite())
    };
    let (mut x0, mut x1, mut y0, mut y1) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in pts() {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    for v in vlines {
        x0 = x0.min(v.x);
        x1 = x1.max(v.x);
    }
    if !x0.is_finite() || !x1.is_finite() || x0 >= x1 || !y0.is_finite() || !y1.is_finite() || y0 > y1 {
        return Err("nothing to plot".into());
    }
    let pad = ((y1 - y0) * 0.05).max(1e-12);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let text = font_available();
    let e = |e: &dyn std::fmt::Display| format!("{}: {e}", path.display());
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let mut b = ChartBuilder::on(&root);
    b.margin(12);
    if text {
        b.caption(title, ("sans-serif", 18))
            .x_label_area_size(36)
            .y_label_area_size(56);
    }
    let mut chart = b.build_cartesian_2d(x0..x1, y0..y1).map_err(|x| e(&x))?;
    if text {
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|x| e(&x))?;
    }
    for s in series {
        let c = RGBColor(s.rgb.0, s.rgb.1, s.rgb.2);
        let pts: Vec<(f64, f64)> = s
            .points
            .iter()
            .cloned()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect();
        let drawn = chart
            .draw_series(LineSeries::new(pts, c.stroke_width(2)))
            .map_err(|x| e(&x))?;
        if text {
            drawn
                .label(s.name.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
        }
    }
    for v in vlines {
        let c = RGBColor(v.rgb.0, v.rgb.1, v.rgb.2);
        let drawn = chart
            .draw_series(LineSeries::new(vec![(v.x, y0), (v.x, y1)], c.stroke_width(1)))
            .map_err(|x| e(&x))?;
        if text {
            drawn
                .label(v.name.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(1)));
        }
    }
    if text {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 12))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|x| e(&x))?;
    }
    root.present().map_err(|x| e(&x))?;
    Ok(())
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
