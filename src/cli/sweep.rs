//! `drape sweep expand|run|collect SWEEP --out DIR`: parameter studies
//! (the format and the output layout are in `study::sweep`).

use std::io::IsTerminal;
use std::path::PathBuf;

use crate::study::sweep;

use super::bad;

#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    #[command(subcommand)]
    what: SweepCmd,
}

#[derive(clap::Subcommand, Debug)]
enum SweepCmd {
    /// Write one validated scene per variant and DIR/manifest.json.
    Expand(Common),
    /// Run every variant without a result, N processes at a time.
    Run(RunArgs),
    /// Tabulate report fields against the axes: DIR/table.csv, table.md, plot.png.
    Collect(CollectArgs),
}

#[derive(clap::Args, Debug)]
struct Common {
    /// Sweep file (JSON).
    sweep: PathBuf,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
struct RunArgs {
    #[command(flatten)]
    common: Common,
    /// Variants run at the same time (each a `drape run` process).
    #[arg(long, default_value_t = 1)]
    jobs: usize,
}

#[derive(clap::Args, Debug)]
struct CollectArgs {
    #[command(flatten)]
    common: Common,
    /// Report fields to tabulate, as dotted paths (comma-separated), e.g.
    /// `energy_rel_drift,youngs_modulus.ratio_to_k`.
    #[arg(long, value_delimiter = ',', required = true)]
    fields: Vec<String>,
    /// Plot this field (default: the first of --fields) against the axis --x.
    #[arg(long)]
    plot: Option<String>,
    /// The axis (its JSON pointer) on the plot's x axis.
    #[arg(long)]
    x: Option<String>,
}

fn load(c: &Common) -> anyhow::Result<sweep::Sweep> {
    sweep::load(&c.sweep).map_err(|e| bad(e.to_string()))
}

pub fn cmd_sweep(a: SweepArgs) -> anyhow::Result<()> {
    match a.what {
        SweepCmd::Expand(c) => {
            let s = load(&c)?;
            let m = sweep::expand(&s, &c.out).map_err(|e| bad(e.to_string()))?;
            println!(
                "{}: {} variants in {}",
                s.name,
                m.variants.len(),
                c.out.join("manifest.json").display()
            );
            Ok(())
        }
        SweepCmd::Run(r) => {
            if r.jobs == 0 || r.jobs > 256 {
                return Err(bad(format!("--jobs: must be between 1 and 256 (got {})", r.jobs)));
            }
            let s = load(&r.common)?;
            let exe =
                std::env::current_exe().map_err(|e| anyhow::anyhow!("cannot find the drape binary: {e}"))?;
            let bar = std::io::stderr().is_terminal().then(|| {
                let b = indicatif::ProgressBar::new(0);
                b.set_style(
                    indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} variants {msg} ({eta})")
                        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
                );
                b
            });
            let progress = |done: usize, total: usize, id: &str| {
                if let Some(b) = &bar {
                    b.set_length(total as u64);
                    b.set_position(done as u64);
                    b.set_message(id.to_string());
                }
            };
            let counts =
                sweep::run(&s, &r.common.out, &exe, r.jobs, &progress).map_err(|e| bad(e.to_string()))?;
            if let Some(b) = bar {
                b.finish_and_clear();
            }
            for (id, values, e) in &counts.failed {
                eprintln!("failed: {id} ({values}): {e}");
            }
            println!(
                "{}: ran {}, skipped {} (already done), failed {}",
                s.name,
                counts.ran,
                counts.skipped,
                counts.failed.len()
            );
            if counts.failed.is_empty() {
                Ok(())
            } else {
                Err(anyhow::anyhow!(
                    "{} of {} variants failed (their errors are in {}/results/ID.error.json)",
                    counts.failed.len(),
                    counts.ran + counts.failed.len() + counts.skipped,
                    r.common.out.display()
                ))
            }
        }
        SweepCmd::Collect(c) => {
            let s = load(&c.common)?;
            let plot_field = c
                .plot
                .clone()
                .or_else(|| c.x.as_ref().map(|_| c.fields[0].clone()));
            let plot = match (&plot_field, &c.x) {
                (Some(f), Some(x)) => Some((f.as_str(), x.as_str())),
                (Some(_), None) => return Err(bad("--plot: needs --x, the axis to plot against")),
                _ => None,
            };
            let t = sweep::collect(&s, &c.common.out, &c.fields, plot).map_err(|e| bad(e.to_string()))?;
            println!(
                "{}: {} rows in {}{}",
                s.name,
                t.rows.len(),
                c.common.out.join("table.csv").display(),
                if t.missing.is_empty() {
                    String::new()
                } else {
                    format!(
                        " ({} without a result: {})",
                        t.missing.len(),
                        t.missing.join(", ")
                    )
                }
            );
            Ok(())
        }
    }
}
