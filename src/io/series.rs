//! Parachute outputs: the series CSV (`--series-csv`), the series PNG plots
//! (`--series-png`) and the opening snapshots, all fed from the coupling's
//! measurements (`fluid::coupling::ChuteDiag`).

use crate::sim::mesh::Mesh;

use crate::run::frame::Frame;
use crate::run::session::Session;
use crate::run::sink::{FrameSink, SinkError};
use std::io::Write;

/// Header of [`SeriesCsvSink`]'s file.
pub const SERIES_HEADER: &str = "t,step,projected_area,drag,force_x,force_y,force_z,payload_vx,payload_vy,payload_vz,payload_airspeed,line_tension_mean,line_tension_max,lines_taut,line_pull,substeps,dt_fluid,div_after,pressure_iters,kinetic,potential,area,slip_before,slip_after";

/// `drape run --series-csv FILE`: one row per output frame with the
/// parachute measurements ([`ChuteDiag`]), the last fluid step's force,
/// sub-step count, Δt_f, divergence and CG iterations, the energies, and
/// the largest normal slip |(u − v)·n − σ[p]| of the last exchange round
/// before and after its sweeps (m/s; how well the canopy blocks the flow).
#[derive(Debug)]
pub struct SeriesCsvSink {
    path: String,
    out: std::io::BufWriter<std::fs::File>,
}

impl SeriesCsvSink {
    pub fn create(path: &str) -> Result<Self, SinkError> {
        let err = |e: std::io::Error| SinkError {
            path: path.into(),
            reason: format!("cannot create: {e}"),
        };
        let f = std::fs::File::create(path).map_err(err)?;
        let mut out = std::io::BufWriter::new(f);
        writeln!(out, "{SERIES_HEADER}").map_err(err)?;
        Ok(Self {
            path: path.into(),
            out,
        })
    }
}

impl FrameSink for SeriesCsvSink {
    fn frame(&mut self, session: &Session, frame: &Frame) -> Result<(), SinkError> {
        let d = session.chute_diag().unwrap_or_default();
        let last = session.coupling.as_ref().map(|c| c.last).unwrap_or_default();
        let g = &frame.diag;
        writeln!(
            self.out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            frame.sim_time,
            frame.step,
            d.projected_area,
            d.drag,
            last.force[0],
            last.force[1],
            last.force[2],
            d.payload_velocity[0],
            d.payload_velocity[1],
            d.payload_velocity[2],
            d.payload_airspeed,
            d.line_tension_mean,
            d.line_tension_max,
            d.lines_taut,
            d.line_pull,
            last.substeps,
            last.dt_fluid,
            last.fluid.div_after,
            last.fluid.pressure_iters,
            g.kinetic,
            g.potential,
            g.area,
            last.exchange.max_slip_before,
            last.exchange.max_slip_after
        )
        .map_err(|e| SinkError {
            path: self.path.clone(),
            reason: e.to_string(),
        })
    }

    fn finish(&mut self, _session: &Session) -> Result<(), SinkError> {
        self.out.flush().map_err(|e| SinkError {
            path: self.path.clone(),
            reason: e.to_string(),
        })
    }
}

/// (file suffix, axis label, points, colour) of one time-series plot.
type PlotSpec<'a> = (&'a str, &'a str, &'a Vec<(f64, f64)>, (u8, u8, u8));

/// (depth, screen triangle, shade in [0, 1]) for the painter's algorithm.
type ShadedTriangle = (f64, [(f64, f64); 3], f64);

/// `drape run --series-png DIR`: keeps the projected area, drag and payload
/// airspeed of every frame and `n_snapshots` evenly spaced snapshots of the
/// positions; at the end writes `DIR/<scene>_opening.png` (the snapshots,
/// shaded, seen from the side) and `DIR/<scene>_area.png`,
/// `DIR/<scene>_drag.png`, `DIR/<scene>_payload.png` (time series).
#[derive(Debug)]
pub struct SeriesPngSink {
    dir: std::path::PathBuf,
    duration: f64,
    n_snapshots: usize,
    snapshots: Vec<(f64, Vec<f64>)>,
    area: Vec<(f64, f64)>,
    drag: Vec<(f64, f64)>,
    airspeed: Vec<(f64, f64)>,
    tension: Vec<(f64, f64)>,
}

impl SeriesPngSink {
    /// `duration` (s) spaces the snapshots over the run.
    pub fn create(dir: &std::path::Path, duration: f64, n_snapshots: usize) -> Result<Self, SinkError> {
        std::fs::create_dir_all(dir).map_err(|e| SinkError {
            path: dir.display().to_string(),
            reason: format!("cannot create: {e}"),
        })?;
        Ok(Self {
            dir: dir.to_path_buf(),
            duration,
            n_snapshots: n_snapshots.max(2),
            snapshots: Vec::new(),
            area: Vec::new(),
            drag: Vec::new(),
            airspeed: Vec::new(),
            tension: Vec::new(),
        })
    }
}

impl FrameSink for SeriesPngSink {
    fn frame(&mut self, session: &Session, frame: &Frame) -> Result<(), SinkError> {
        let t = frame.sim_time;
        if let Some(d) = session.chute_diag() {
            self.area.push((t, d.projected_area));
            if session
                .coupling
                .as_ref()
                .is_some_and(|c| c.totals.fluid_steps > 0)
            {
                self.drag.push((t, d.drag));
            }
            if session.scene.canopy.is_some() {
                self.airspeed.push((t, d.payload_airspeed));
                self.tension.push((t, d.line_tension_mean));
            }
        }
        let next = self.snapshots.len();
        let due = self.duration * next as f64 / (self.n_snapshots - 1) as f64;
        if next < self.n_snapshots && t + 1e-9 >= due {
            self.snapshots.push((t, session.world.state.x.clone()));
        }
        Ok(())
    }

    fn finish(&mut self, session: &Session) -> Result<(), SinkError> {
        let name = &session.scene.name;
        let err = |p: &std::path::Path, e: String| SinkError {
            path: p.display().to_string(),
            reason: e,
        };
        if self.snapshots.last().map(|s| s.0) != Some(session.world.state.t) {
            self.snapshots
                .push((session.world.state.t, session.world.state.x.clone()));
        }
        let plots: [PlotSpec; 4] = [
            ("area", "projected canopy area (m²)", &self.area, (20, 90, 200)),
            ("drag", "drag (N)", &self.drag, (200, 40, 40)),
            ("payload", "payload airspeed (m/s)", &self.airspeed, (30, 150, 60)),
            (
                "tension",
                "mean line tension at the payload (N)",
                &self.tension,
                (140, 60, 160),
            ),
        ];
        let mut plotted = false;
        for (file, label, pts, rgb) in plots {
            if pts.len() < 2 {
                continue;
            }
            let p = self.dir.join(format!("{name}_{file}.png"));
            let series = [crate::io::plot::Series {
                name: label.to_string(),
                rgb,
                points: pts.clone(),
            }];
            crate::io::plot::plot_lines(
                &p,
                (720, 360),
                &format!("{name}: {label}"),
                "t (s)",
                label,
                &series,
                &[],
            )
            .map_err(|e| err(&p, e))?;
            // plot_lines registers the plot font on first use.
            plotted = true;
        }
        let text = plotted && std::path::Path::new(crate::io::plot::FONT_PATH).exists();
        let p = self.dir.join(format!("{name}_opening.png"));
        render_snapshots(&p, &session.world.topo.mesh, &self.snapshots, text).map_err(|e| err(&p, e))?;
        Ok(())
    }
}

/// Draws snapshots of the mesh side by side, each seen from 20° above the
/// canopy plane at 30° azimuth: triangles shaded by their normal and painted
/// back to front, curves (lines) as thin dark strokes, time under each.
/// `text` draws the times (the plot font must be registered).
pub fn render_snapshots(
    path: &std::path::Path,
    mesh: &Mesh,
    snaps: &[(f64, Vec<f64>)],
    text: bool,
) -> Result<(), String> {
    use plotters::prelude::*;
    if snaps.is_empty() {
        return Err("no snapshots".into());
    }
    let (az, el) = (30f64.to_radians(), 20f64.to_radians());
    // View coordinates: screen x, screen y (up), depth (towards the viewer).
    let view = |p: [f64; 3]| {
        let xr = p[0] * az.cos() - p[1] * az.sin();
        let yr = p[0] * az.sin() + p[1] * az.cos();
        let sy = p[2] * el.cos() + yr * el.sin();
        let depth = -yr * el.cos() + p[2] * el.sin();
        (xr, sy, depth)
    };
    let (mut x0, mut x1, mut y0, mut y1) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (_, x) in snaps {
        for v in x.chunks_exact(3) {
            let (sx, sy, _) = view([v[0], v[1], v[2]]);
            x0 = x0.min(sx);
            x1 = x1.max(sx);
            y0 = y0.min(sy);
            y1 = y1.max(sy);
        }
    }
    if !(x1 > x0 && y1 > y0) {
        return Err("degenerate snapshots".into());
    }
    let pad = 0.05 * (x1 - x0).max(y1 - y0);
    let (x0, x1, y0, y1) = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
    let panel_h = 420u32;
    let panel_w = ((panel_h as f64) * (x1 - x0) / (y1 - y0)).clamp(120.0, 900.0) as u32;
    let n = snaps.len() as u32;
    let root = BitMapBackend::new(path, (panel_w * n, panel_h + 30)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let panels = root.split_evenly((1, n as usize));
    for (panel, (t, x)) in panels.iter().zip(snaps) {
        let (top, bottom) = panel.split_vertically(panel_h);
        let mut chart = ChartBuilder::on(&top)
            .margin(4)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| e.to_string())?;
        let pt = |i: u32| [x[3 * i as usize], x[3 * i as usize + 1], x[3 * i as usize + 2]];
        let mut tris: Vec<ShadedTriangle> = mesh
            .triangles
            .iter()
            .map(|t| {
                let (a, b, c) = (pt(t[0]), pt(t[1]), pt(t[2]));
                let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
                let w = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
                let nrm = [
                    u[1] * w[2] - u[2] * w[1],
                    u[2] * w[0] - u[0] * w[2],
                    u[0] * w[1] - u[1] * w[0],
                ];
                let l = (nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2])
                    .sqrt()
                    .max(1e-300);
                // Light from the viewer's upper left; both faces lit.
                let light: [f64; 3] = [-0.4, -0.6, 0.7];
                let ll = (light[0] * light[0] + light[1] * light[1] + light[2] * light[2]).sqrt();
                let shade = ((nrm[0] * light[0] + nrm[1] * light[1] + nrm[2] * light[2]) / (l * ll)).abs();
                let (va, vb, vc) = (view(a), view(b), view(c));
                (
                    (va.2 + vb.2 + vc.2) / 3.0,
                    [(va.0, va.1), (vb.0, vb.1), (vc.0, vc.1)],
                    shade,
                )
            })
            .collect();
        tris.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (_, p, shade) in &tris {
            let s = 0.35 + 0.65 * shade;
            let col = RGBColor((235.0 * s) as u8, (120.0 * s) as u8, (40.0 * s) as u8);
            chart
                .draw_series(std::iter::once(Polygon::new(p.to_vec(), col.filled())))
                .map_err(|e| e.to_string())?;
        }
        for c in &mesh.curves {
            let pts: Vec<(f64, f64)> = c
                .verts
                .iter()
                .map(|&v| {
                    let (sx, sy, _) = view(pt(v));
                    (sx, sy)
                })
                .collect();
            chart
                .draw_series(LineSeries::new(pts, RGBColor(60, 60, 60).stroke_width(1)))
                .map_err(|e| e.to_string())?;
        }
        if text {
            bottom
                .draw_text(
                    &format!("t = {t:.3} s"),
                    &("sans-serif", 18).into_font().color(&BLACK),
                    (panel_w as i32 / 2 - 40, 4),
                )
                .map_err(|e| e.to_string())?;
        }
    }
    root.present().map_err(|e| e.to_string())?;
    Ok(())
}
