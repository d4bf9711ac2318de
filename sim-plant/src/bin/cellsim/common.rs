//! Flags every `cellsim` command takes, and small helpers.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use sim_plant::cell::Parameters;

/// Shared flags.
#[derive(Args, Debug, Clone)]
pub struct CommonArgs {
    /// Parameter set: `paper-md`, `experiment`, or a TOML file.
    #[arg(long, default_value = "paper-md")]
    pub params: String,
    /// Base seed; run k uses seed + k.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print one JSON object on stdout instead of text.
    #[arg(long)]
    pub json: bool,
    /// Write K(t) (normalised, once a period) as CSV to this file.
    #[arg(long)]
    pub trace: Option<PathBuf>,
}

impl CommonArgs {
    /// The parameter set, with `n` overridden if given.
    pub fn parameters(&self, n: Option<usize>) -> anyhow::Result<Parameters> {
        let mut p = Parameters::load(&self.params)?;
        if let Some(n) = n {
            p.n = n;
        }
        p.validate()?;
        Ok(p)
    }
}

/// A progress bar on stderr (hidden when stderr is not a terminal).
pub fn progress(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    let style =
        ProgressStyle::with_template("{msg} [{elapsed_precise}] {wide_bar} {pos}/{len} ({eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar());
    pb.set_style(style);
    pb.set_message(what.to_string());
    pb
}

/// Write `(run, t/T, K_n)` rows as CSV.
pub fn write_trace(path: &PathBuf, runs: &[(String, &[(f64, f64)])]) -> anyhow::Result<()> {
    let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    writeln!(w, "run,t_over_T,K_n")?;
    for (name, rows) in runs {
        for (t, k) in rows.iter() {
            writeln!(w, "{name},{t},{k:e}")?;
        }
    }
    w.flush()?;
    Ok(())
}

/// Peak resident memory of this process (VmHWM), KiB, if /proc tells.
pub fn peak_rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}
