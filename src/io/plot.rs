//! The small line-plot helper behind every PNG drape writes (plotters,
//! bitmap backend): spectra, work–precision, parachute series.

use std::path::Path;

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
