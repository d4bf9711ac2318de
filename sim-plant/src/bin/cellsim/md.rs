//! The MD commands: fixed-point, homogeneous, nucleus, bench.

use std::time::Instant;

use anyhow::{bail, Context};
use clap::Args;
use rayon::prelude::*;
use serde_json::json;
use sim_plant::cell::protocols::{self, RunOutcome};
use sim_plant::cell::{Cell, Parameters};

use crate::common::{peak_rss_kib, progress, write_trace, CommonArgs};

/// `cellsim fixed-point`.
#[derive(Args, Debug)]
pub struct FixedPointArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// Period budget per start.
    #[arg(long, default_value_t = 5000)]
    max_periods: usize,
    /// Convergence tolerance on the stroboscopic (height, v_z), σ and √(gσ).
    #[arg(long, default_value_t = 1e-10)]
    tol: f64,
    /// Starts per Γ: the first at rest mid-gap, the others random from --seed (positions
    /// across the gap, v_z up to three times the plate's peak speed).
    #[arg(long, default_value_t = 16)]
    starts: usize,
    /// Γ values to map (a list 2.1,2.3 or a range 2.0:3.0:0.1); the amplitude is set to give
    /// each. Default: the parameter set's own Γ.
    #[arg(long)]
    gamma: Option<String>,
}

/// `params` with the amplitude that gives the peak acceleration `gamma`.
fn at_gamma(params: &Parameters, gamma: f64) -> anyhow::Result<Parameters> {
    let mut p = params.clone();
    // Γ is linear in the amplitude for every drive and convention.
    let g0 = p.gamma();
    if g0.is_nan() || g0 <= 0.0 {
        bail!("the parameter set has Γ = {g0}: cannot scale its amplitude to Γ = {gamma}");
    }
    p.amplitude *= gamma / g0;
    p.validate()
        .with_context(|| format!("the amplitude for Γ = {gamma}"))?;
    Ok(p)
}

pub fn fixed_point(a: FixedPointArgs) -> anyhow::Result<()> {
    let base = a.common.parameters(None)?;
    if a.starts == 0 {
        bail!("--starts must be at least 1");
    }
    let gammas = match &a.gamma {
        Some(s) => parse_values("--gamma", s)?,
        None => vec![base.gamma()],
    };
    if let Some(g) = gammas.iter().find(|g| !(g.is_finite() && **g > 0.0)) {
        bail!("--gamma values must be positive, got {g}");
    }
    let mut search = protocols::Search {
        starts: a.starts,
        seed: a.common.seed,
        max_periods: a.max_periods,
        tol: a.tol,
        near: None,
    };
    // From the highest Γ down, each map also starts from the in-phase orbit found at the
    // Γ above (continuation: the absorbing state as Γ is lowered slowly).
    let mut order: Vec<usize> = (0..gammas.len()).collect();
    order.sort_by(|&i, &j| gammas[j].total_cmp(&gammas[i]));
    let mut maps = vec![None; gammas.len()];
    for i in order {
        let g = gammas[i];
        let p = if a.gamma.is_some() {
            at_gamma(&base, g)?
        } else {
            base.clone()
        };
        let map = protocols::attractors(&p, &search)?;
        search.near = map
            .in_phase()
            .map(|at| (at.orbit.height, at.orbit.vz))
            .or(search.near);
        maps[i] = Some((p.amplitude, map));
    }
    let maps: Vec<(f64, protocols::AttractorMap)> = maps.into_iter().flatten().collect();
    if a.common.json {
        let rows: Vec<_> = maps
            .iter()
            .map(|(amp, m)| json!({"amplitude": amp, "map": m}))
            .collect();
        println!(
            "{}",
            json!({ "command": "fixed-point", "params": a.common.params, "seed": a.common.seed,
                    "starts": a.starts, "max_periods": a.max_periods, "tol": a.tol, "maps": rows })
        );
        return Ok(());
    }
    for (amp, m) in &maps {
        let fixed = |c: bool| if c { "converged" } else { "did not converge" };
        println!(
            "Γ = {:.4} (A = {amp:.5} σ): {} attractor(s); of {} random starts {} did not converge in {} periods; the start at rest {}{}",
            m.gamma,
            m.attractors.len(),
            m.random_starts,
            m.unconverged,
            a.max_periods,
            fixed(m.rest_converged),
            m.near_converged
                .map_or(String::new(), |c| format!(", the continuation start {}", fixed(c))),
        );
        for at in &m.attractors {
            let o = &at.orbit;
            let impacts: Vec<String> = o
                .impacts
                .iter()
                .map(|i| {
                    let plate = match i.plate {
                        protocols::Plate::Bottom => "bottom",
                        protocols::Plate::Lid => "lid",
                    };
                    format!("{plate} at {:.3} T, {:.4} √(gσ)", i.phase, i.speed)
                })
                .collect();
            let fixed_starts = match (at.from_rest, at.from_near) {
                (true, true) => " [at rest, continuation]",
                (true, false) => " [at rest]",
                (false, true) => " [continuation]",
                (false, false) => "",
            };
            println!(
                "  {:>5.1} %{fixed_starts} period {}{}: {}{}{}",
                100.0 * at.basin,
                o.period,
                if at.in_phase { " (in phase)" } else { "" },
                if impacts.is_empty() {
                    "no impact".into()
                } else {
                    impacts.join("; ")
                },
                if o.collapse_impacts > 0 {
                    format!("; {} collapse bounces", o.collapse_impacts)
                } else {
                    String::new()
                },
                if o.sticks > 0 {
                    format!("; rests {}× per orbit", o.sticks)
                } else {
                    String::new()
                },
            );
            println!(
                "          at phase 0: height {:.6} σ, v_z {:.6} √(gσ); converged after {} periods",
                o.height, o.vz, o.periods
            );
        }
    }
    Ok(())
}

/// `cellsim homogeneous`.
#[derive(Args, Debug)]
pub struct HomogeneousArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// Number of grains (overrides the parameter set).
    #[arg(long)]
    n: Option<usize>,
    /// Independent runs (seeds seed, seed+1, …), spread over the cores.
    #[arg(long, default_value_t = 8)]
    runs: usize,
    /// Time limit per run, periods T.
    #[arg(long, default_value_t = 20000.0)]
    t_max: f64,
}

fn summarise(outs: &[RunOutcome]) -> serde_json::Value {
    let taus: Vec<f64> = outs.iter().filter_map(|o| o.tau).collect();
    let st = protocols::stats(&taus);
    let undecided = outs.iter().filter(|o| o.undecided == Some(true)).count();
    json!({
        "absorbed": taus.len(),
        "undecided": undecided,
        "runs": outs.len(),
        "absorbed_fraction": taus.len() as f64 / outs.len().max(1) as f64,
        "tau_mean": st.mean, "tau_std": st.std, "tau_stderr": st.stderr,
    })
}

/// Runs that failed: (seed, error).
type Failures = Vec<(u64, String)>;

/// Run every seed (in parallel); a failed run is reported, not fatal to the others.
fn run_many(
    seeds: Vec<u64>,
    t_max: f64,
    label: &str,
    f: impl Fn(u64, &(dyn Fn() + Sync)) -> Result<RunOutcome, sim_plant::cell::CellError> + Sync,
) -> anyhow::Result<(Vec<RunOutcome>, Failures)> {
    let pb = progress((seeds.len() as f64 * t_max) as u64, label);
    let tick = || pb.inc(1);
    let results: Vec<(u64, Result<RunOutcome, String>)> = seeds
        .par_iter()
        .map(|&s| {
            let o = f(s, &tick);
            if let Ok(o) = &o {
                pb.inc((t_max - o.t_end).max(0.0) as u64);
            }
            (s, o.map_err(|e| e.to_string()))
        })
        .collect();
    pb.finish_and_clear();
    let mut outs = Vec::new();
    let mut failed = Vec::new();
    for (s, r) in results {
        match r {
            Ok(o) => outs.push(o),
            Err(e) => {
                eprintln!("cellsim: run with seed {s} failed: {e}");
                failed.push((s, e));
            }
        }
    }
    if outs.is_empty() {
        bail!("every run failed");
    }
    Ok((outs, failed))
}

fn failures_json(f: &Failures) -> serde_json::Value {
    json!(f
        .iter()
        .map(|(s, e)| json!({"seed": s, "error": e}))
        .collect::<Vec<_>>())
}

pub fn homogeneous(a: HomogeneousArgs) -> anyhow::Result<()> {
    let p = a.common.parameters(a.n)?;
    if a.runs == 0 || a.t_max.is_nan() || a.t_max <= 0.0 {
        bail!("--runs and --t-max must be positive");
    }
    let seeds: Vec<u64> = (0..a.runs as u64).map(|k| a.common.seed + k).collect();
    let keep = a.common.trace.is_some();
    let t0 = Instant::now();
    let (outs, failed) = run_many(seeds, a.t_max, "homogeneous", |s, tick| {
        protocols::homogeneous_run(&p, s, a.t_max, keep, tick)
    })?;
    let wall = t0.elapsed().as_secs_f64();
    if let Some(path) = &a.common.trace {
        let rows: Vec<(String, &[(f64, f64)])> = outs
            .iter()
            .map(|o| (o.seed.to_string(), &o.trace[..]))
            .collect();
        write_trace(path, &rows)?;
    }
    let summary = summarise(&outs);
    // The paper's fit belongs to its bi-parabolic MD set only.
    // The paper's fit belongs to its bi-parabolic MD set in its 100σ × 100σ box only.
    let paper =
        (p.drive == sim_plant::cell::DriveKind::Biparabolic && p.lx == 100.0 && p.ly == 100.0)
            .then(|| protocols::paper_tau(p.n));
    if a.common.json {
        let runs: Vec<_> = outs
            .iter()
            .map(|o| json!({"seed": o.seed, "tau": o.tau, "t_end": o.t_end, "events": o.events, "collisions": o.collisions}))
            .collect();
        println!(
            "{}",
            json!({"command": "homogeneous", "params": a.common.params, "n": p.n, "t_max": a.t_max,
                   "summary": summary, "paper_tau": paper, "runs": runs, "failed": failures_json(&failed),
                   "wall_seconds": wall})
        );
    } else {
        for o in &outs {
            match o.tau {
                Some(t) => println!("seed {}: τ = {t} T", o.seed),
                None => println!("seed {}: not absorbed within {} T", o.seed, o.t_end),
            }
        }
        println!(
            "N = {}: absorbed {}/{}; ⟨τ⟩ = {:.1} T, σ_τ = {:.1} T, s.e. {:.1} T (absorbed runs); paper fit {} T; {:.1} s",
            p.n, summary["absorbed"], summary["runs"], summary["tau_mean"].as_f64().unwrap_or(f64::NAN),
            summary["tau_std"].as_f64().unwrap_or(f64::NAN), summary["tau_stderr"].as_f64().unwrap_or(f64::NAN),
            paper.map_or("n/a".to_string(), |t| format!("{t:.1}")), wall
        );
    }
    Ok(())
}

/// `cellsim nucleus`.
#[derive(Args, Debug)]
pub struct NucleusArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// Number of grains (overrides the parameter set).
    #[arg(long)]
    n: Option<usize>,
    /// Nucleus radii, σ: a list `10,20,30` or a range `start:stop:step` (inclusive).
    #[arg(long)]
    radius: String,
    /// Runs per radius.
    #[arg(long, default_value_t = 8)]
    runs: usize,
    /// Time limit per run, periods T (the paper's t_nucl).
    #[arg(long, default_value_t = 1400.0)]
    t_nucl: f64,
}

/// A list `a,b,c` or a range `start:stop:step` given to `flag`.
fn parse_values(flag: &str, s: &str) -> anyhow::Result<Vec<f64>> {
    let bad = || format!("bad {flag} {s:?}: want a list 10,20 or a range start:stop:step");
    if s.contains(':') {
        let v: Vec<f64> = s
            .split(':')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .with_context(bad)?;
        let [a, b, d] = v[..] else { bail!(bad()) };
        if !(d > 0.0 && b >= a && ((b - a) / d) < 1e4) {
            bail!(bad());
        }
        let k = ((b - a) / d + 1e-9).floor() as usize;
        Ok((0..=k).map(|i| a + i as f64 * d).collect())
    } else {
        s.split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .with_context(bad)
    }
}

pub fn nucleus(a: NucleusArgs) -> anyhow::Result<()> {
    let p = a.common.parameters(a.n)?;
    let radii = parse_values("--radius", &a.radius)?;
    if radii.iter().any(|r| !(r.is_finite() && *r >= 0.0)) || a.runs == 0 {
        bail!("radii must be finite and >= 0, --runs positive");
    }
    let fp = protocols::fixed_point(&p, 5000, 1e-10)?;
    if !fp.converged {
        bail!("the fixed point did not converge: {fp:?}");
    }
    let t0 = Instant::now();
    let mut per_radius = Vec::new();
    let mut traces = Vec::new();
    for (ri, &r) in radii.iter().enumerate() {
        let seeds: Vec<u64> = (0..a.runs as u64)
            .map(|k| a.common.seed + 1000 * ri as u64 + k)
            .collect();
        let keep = a.common.trace.is_some();
        let (outs, failed) = run_many(seeds, a.t_nucl, &format!("R = {r}"), |s, tick| {
            protocols::nucleus_run(&p, &fp, s, r, a.t_nucl, keep, tick)
        })?;
        let absorbed = outs.iter().filter(|o| o.tau.is_some()).count();
        let lambda = absorbed as f64 / outs.len() as f64;
        if !a.common.json {
            let undecided = outs.iter().filter(|o| o.undecided == Some(true)).count();
            println!(
                "R = {r} σ: λ = {lambda:.3} ({absorbed}/{}; {undecided} undecided at t_nucl, nucleus still in phase)",
                outs.len()
            );
        }
        for o in &outs {
            traces.push((format!("R{r}-{}", o.seed), o.trace.clone()));
        }
        let mut summary = summarise(&outs);
        summary["failed"] = failures_json(&failed);
        per_radius.push((r, lambda, summary));
    }
    if let Some(path) = &a.common.trace {
        let rows: Vec<(String, &[(f64, f64)])> =
            traces.iter().map(|(n, t)| (n.clone(), &t[..])).collect();
        write_trace(path, &rows)?;
    }
    let pts: Vec<analysis::sweep::TanhPoint> = per_radius
        .iter()
        .map(|(r, _, s)| analysis::sweep::TanhPoint {
            radius: *r,
            absorbed: s["absorbed"].as_u64().unwrap_or(0) as usize,
            runs: s["runs"].as_u64().unwrap_or(0) as usize,
        })
        .collect();
    // Refused, with the reason, when the radii bracket no transition.
    let fit = analysis::sweep::fit_tanh(&pts);
    let wall = t0.elapsed().as_secs_f64();
    if a.common.json {
        let rows: Vec<_> = per_radius
            .iter()
            .map(|(r, l, s)| json!({"radius": r, "lambda": l, "summary": s}))
            .collect();
        println!(
            "{}",
            json!({"command": "nucleus", "params": a.common.params, "n": p.n, "t_nucl": a.t_nucl, "fixed_point": fp,
                   "lambda": rows, "fit": fit.as_ref().ok(),
                   "no_fit": fit.as_ref().err().map(|e| e.to_string()), "wall_seconds": wall})
        );
    } else {
        match &fit {
            Ok(f) => println!(
                "tanh fit: R_c = {:.2} ± {} σ, Δ = {:.2} ± {} σ ({wall:.1} s)",
                f.r_c.value,
                f.r_c.sigma.map_or("?".into(), |s| format!("{s:.2}")),
                f.delta.value,
                f.delta.sigma.map_or("?".into(), |s| format!("{s:.2}")),
            ),
            Err(e) => println!("no tanh fit: {e} ({wall:.1} s)"),
        }
    }
    Ok(())
}

/// `cellsim bench`.
#[derive(Args, Debug)]
pub struct BenchArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// Grains for the paper-md part.
    #[arg(long, default_value_t = 5160)]
    n: usize,
    /// Periods to fluidize before measuring.
    #[arg(long, default_value_t = 20.0)]
    warmup: f64,
    /// Periods measured for paper-md.
    #[arg(long, default_value_t = 100.0)]
    periods: f64,
    /// Periods simulated for the experiment cell (70 Hz: 700 periods = 10 s).
    #[arg(long, default_value_t = 700.0)]
    exp_periods: f64,
}

fn measure(
    p: &Parameters,
    seed: u64,
    warmup: f64,
    periods: f64,
) -> anyhow::Result<serde_json::Value> {
    let mut cell = Cell::new(p.clone(), seed)?;
    let t_per = p.period();
    cell.advance_to(warmup * t_per)?;
    let c0 = *cell.counters();
    let t0 = Instant::now();
    cell.advance_to((warmup + periods) * t_per)?;
    let wall = t0.elapsed().as_secs_f64();
    let c1 = *cell.counters();
    let coll = (c1.collisions() - c0.collisions()) as f64;
    let sim_md = periods * t_per;
    Ok(json!({
        "n": p.n, "periods": periods, "wall_seconds": wall,
        "collisions_per_s": coll / wall,
        "pair_collisions_per_s": (c1.pair_collisions - c0.pair_collisions) as f64 / wall,
        "plate_collisions_per_s": (c1.plate_collisions - c0.plate_collisions) as f64 / wall,
        "events_per_s": (c1.events - c0.events) as f64 / wall,
        "stale_per_event": (c1.stale - c0.stale) as f64 / (c1.events - c0.events).max(1) as f64,
        "periods_per_s": periods / wall,
        "md_time_per_wall_second": sim_md / wall,
        "collisions_per_grain_per_period": coll / (p.n as f64 * periods),
        "k_n_end": cell.normalised_kinetic_energy(),
        "queue_len": cell.queue_len(),
    }))
}

pub fn bench(a: BenchArgs) -> anyhow::Result<()> {
    let p = a.common.parameters(Some(a.n))?;
    let paper = measure(&p, a.common.seed, a.warmup, a.periods)?;
    let e = Parameters::experiment();
    let mut exp = measure(&e, a.common.seed, 10.0, a.exp_periods)?;
    // σ = 3 mm: one MD time unit is √(σ/g) = 17.49 ms.
    let unit_s = (0.003f64 / 9.81).sqrt();
    let md_rate = exp["md_time_per_wall_second"].as_f64().unwrap_or(f64::NAN);
    exp["sim_seconds_per_wall_second"] = json!(md_rate * unit_s);
    let rss = peak_rss_kib();
    if a.common.json {
        println!(
            "{}",
            json!({"command": "bench", "paper_md": paper, "experiment": exp, "peak_rss_kib": rss,
                              "threads": 1})
        );
    } else {
        println!(
            "paper-md N = {}: {:.3e} collisions/s, {:.3e} events/s, {:.2} periods/s",
            a.n,
            paper["collisions_per_s"].as_f64().unwrap_or(f64::NAN),
            paper["events_per_s"].as_f64().unwrap_or(f64::NAN),
            paper["periods_per_s"].as_f64().unwrap_or(f64::NAN)
        );
        println!(
            "experiment N = 400: {:.1} simulated s per wall s",
            md_rate * unit_s
        );
        if let Some(r) = rss {
            println!("peak RSS {r} KiB");
        }
    }
    Ok(())
}
