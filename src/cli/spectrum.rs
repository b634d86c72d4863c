//! `drape spectrum`: record a probe, FFT its tangential and normal
//! displacement, write CSV + PNG with the cut-off ν_c.

use serde::Serialize;

use super::{SpectrumArgs, bad, create_dir, load_scene, print_json, set_threads};
use crate::run::session::Session;
use crate::scene;
use crate::study::spectrum::{self, Spectrum};

/// `drape spectrum --json`; frequencies in Hz.
#[derive(Debug, Serialize)]
struct SpectrumReport<'a> {
    scene: &'a str,
    probe: &'a str,
    vertex: u32,
    samples: usize,
    df_hz: f64,
    nu_c_hz: f64,
    lanczos_hz: f64,
    highest_tangential_hz: f64,
    highest_normal_hz: f64,
    peak_tangential_hz: f64,
    peak_normal_hz: f64,
    /// The normal motion's peak is below the tangential one's.
    normal_slower: bool,
    stable: bool,
    csv: String,
    png: String,
}

/// The probe `--probe` names: one of the scene's probes, or a vertex index
/// (added to the scene as probe `v<index>`). Returns its index in `scene.probes`.
fn resolve_probe(scene: &mut scene::Scene, arg: &str) -> anyhow::Result<usize> {
    if let Some(i) = scene.probes.iter().position(|p| p.name == arg) {
        return Ok(i);
    }
    let v: usize = arg.parse().map_err(|_| {
        let names: Vec<&str> = scene.probes.iter().map(|p| p.name.as_str()).collect();
        bad(format!(
            "--probe: '{arg}' is neither a vertex index nor a probe of the scene ({})",
            names.join(", ")
        ))
    })?;
    if v >= scene.mesh.n_verts() {
        return Err(bad(format!(
            "--probe: vertex {v} out of range (mesh has {} vertices)",
            scene.mesh.n_verts()
        )));
    }
    scene.probes.push(scene::Probe {
        name: format!("v{v}"),
        vertex: v as u32,
    });
    Ok(scene.probes.len() - 1)
}

pub(super) fn cmd_spectrum(a: SpectrumArgs) -> anyhow::Result<()> {
    set_threads(a.threads)?;
    let mut scene = load_scene(&a.scene)?;
    let probe = resolve_probe(&mut scene, &a.probe)?;
    let duration = match a.duration {
        Some(d) if d.is_finite() && d > 0.0 => d,
        Some(d) => return Err(bad(format!("--duration: must be a finite number > 0 (got {d})"))),
        None => scene.duration,
    };
    create_dir(&a.out, "--out")?;
    let mut session = Session::new(scene);
    let dt = session.world.params().dt;
    let steps = (duration / dt).round().max(2.0) as u64;
    // At most 2^18 samples: sample every few steps on very long runs.
    let every = steps.div_ceil(1 << 18).max(1);
    let series = spectrum::record(&mut session, probe, steps, every);
    let s = spectrum::analyse(&session, &series);
    let name = &session.scene.name;
    let csv = a.out.join(format!("{name}_spectrum.csv"));
    let png = a.out.join(format!("{name}_spectrum.png"));
    spectrum::write_csv(&csv, &s).map_err(|e| anyhow::anyhow!("{}: {e}", csv.display()))?;
    let the_probe = &session.scene.probes[probe];
    let title = format!(
        "{name}: probe '{}' (k/m = {:.0})",
        the_probe.name,
        session.world.params().k / session.world.params().m
    );
    spectrum::plot_spectrum(&png, &title, &s).map_err(|e| anyhow::anyhow!(e))?;
    let normal_slower = s.peak_normal < s.peak_tangential;
    if a.json {
        return print_json(&SpectrumReport {
            scene: name,
            probe: &the_probe.name,
            vertex: the_probe.vertex,
            samples: s.samples,
            df_hz: s.df,
            nu_c_hz: s.nu_c,
            lanczos_hz: s.lanczos_hz,
            highest_tangential_hz: s.highest_tangential,
            highest_normal_hz: s.highest_normal,
            peak_tangential_hz: s.peak_tangential,
            peak_normal_hz: s.peak_normal,
            normal_slower,
            stable: s.stable,
            csv: csv.display().to_string(),
            png: png.display().to_string(),
        });
    }
    print_text(name, &s, series.dt, normal_slower);
    println!("  wrote {} and {}", csv.display(), png.display());
    Ok(())
}

fn print_text(name: &str, s: &Spectrum, sample_dt: f64, normal_slower: bool) {
    println!(
        "{name}: {} samples at {:.4e} s, resolution {:.4} Hz{}",
        s.samples,
        sample_dt,
        s.df,
        if s.stable {
            ""
        } else {
            " (UNSTABLE: stopped early)"
        }
    );
    println!(
        "  ν_c = sqrt(M k/m)/2π = {:.3} Hz; Lanczos ω_max/2π = {:.3} Hz",
        s.nu_c, s.lanczos_hz
    );
    println!(
        "  highest frequency > {:.0} % of peak: tangential {:.3} Hz, normal {:.3} Hz",
        100.0 * spectrum::CARRIED,
        s.highest_tangential,
        s.highest_normal
    );
    println!(
        "  peak: tangential {:.3} Hz, normal {:.3} Hz (normal {} slower)",
        s.peak_tangential,
        s.peak_normal,
        if normal_slower { "is" } else { "is not" }
    );
}
