//! `drape oscillator`: the scalar test y' = iωy (SPEC Table 1).

use serde::Serialize;

use super::{MaybeInf, OscArgs, bad, parse_scheme, print_json};
use crate::sim::integrate::{self, Scheme};

/// One row of `drape oscillator --json` (contract in DESIGN.md); several
/// rows print as an array.
#[derive(Debug, Serialize)]
struct OscRow {
    scheme: &'static str,
    omega_dt: f64,
    steps: u64,
    /// Measured relative energy change after `steps` steps.
    energy_rel_change: MaybeInf,
    /// χ^(2N) − 1 from the scheme's growth factor, where one is known.
    analytic: Option<MaybeInf>,
}

pub(super) fn cmd_oscillator(a: OscArgs) -> anyhow::Result<()> {
    if !(a.omega_dt.is_finite() && a.omega_dt > 0.0) {
        return Err(bad(format!(
            "--omega-dt: must be a finite number > 0 (got {})",
            a.omega_dt
        )));
    }
    let schemes: Vec<Scheme> = if a.scheme == "all" {
        Scheme::ALL.to_vec()
    } else {
        vec![parse_scheme(&a.scheme, "--scheme")?]
    };
    if a.steps.iter().any(|&n| n == 0 || n > 100_000_000) {
        return Err(bad("--steps: each must be between 1 and 100000000"));
    }
    let mut rows = Vec::new();
    for &s in &schemes {
        for &n in &a.steps {
            let change = integrate::oscillator_energy_change(s, a.omega_dt, n);
            let analytic = integrate::analytic_growth_factor(s, a.omega_dt).map(|g| g.powf(n as f64) - 1.0);
            rows.push((s, n, change, analytic));
        }
    }
    if a.json {
        let out: Vec<OscRow> = rows
            .iter()
            .map(|&(s, n, c, an)| OscRow {
                scheme: s.name(),
                omega_dt: a.omega_dt,
                steps: n,
                energy_rel_change: c.into(),
                analytic: an.map(MaybeInf::from),
            })
            .collect();
        return match out.as_slice() {
            [one] => print_json(one),
            _ => print_json(&out),
        };
    }
    println!(
        "scalar test y' = iωy, ωΔt = {}: relative energy change ΔE/E0",
        a.omega_dt
    );
    println!(
        "{:<18} {:>10} {:>14} {:>14}",
        "scheme", "steps", "measured", "analytic χ²ᴺ−1"
    );
    for (s, n, c, an) in rows {
        let an = an
            .map(|v| format!("{v:>14.4e}"))
            .unwrap_or_else(|| format!("{:>14}", "-"));
        println!("{:<18} {:>10} {:>14.4e} {}", s.name(), n, c, an);
    }
    Ok(())
}
