//! From results to the paper's tables and figures, per grid point and model variant.
//!
//! A *variant* is a grid point without its series key: `n` for the homogeneous protocol
//! (⟨τ⟩(N) per variant, with the paper's double-exponential fit), `radius` for the nucleus
//! protocol (λ(R) per variant with the tanh fit of R_c and Δ, then R_c(N) across `n`),
//! `control.setpoint` for closed-loop runs of the simulated rig (⟨τ⟩(Γ) per variant, see
//! [`closed_loop`]). The other protocols get a table of their numeric outputs per point
//! (mean and standard deviation over the realizations).
//!
//! Every result file is checked (complete, this campaign's, this task's) before it is used;
//! tasks without a result are listed as missing, never guessed.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::spec::Protocol;
use crate::store::{point_label, Meta, Store, TaskResult};
use crate::CampaignError;

mod closed_loop;
pub use closed_loop::ClosedLoopPoint;

/// A grid point or a variant: key → value.
pub type Point = BTreeMap<String, toml::Value>;

/// The homogeneous protocol at one grid point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HomogeneousPoint {
    /// The grid point.
    pub point: Point,
    /// Number of grains.
    pub n: f64,
    /// Time limit, periods T.
    pub t_max: f64,
    /// τ of the absorbed realizations, periods T, in task order.
    pub taus: Vec<f64>,
    /// End times of the realizations that did not absorb (censored at t_max), periods T.
    pub censored: Vec<f64>,
    /// Statistics with censoring.
    pub stats: analysis::sweep::CensoredTimes,
    /// The paper's fit exp[6.13 + exp(0.0394 (N − 5127))] at this N (bi-parabolic drive in
    /// the paper's 100σ × 100σ box only).
    pub paper_tau: Option<f64>,
    /// The drive's Γ, if the program reports it (`gamma` in its output).
    pub gamma: Option<f64>,
}

/// ⟨τ⟩(Γ) of one variant (grid point without `amplitude`), with the experiment's laws
/// (⟨τ⟩/T = exp[a + exp(c (Γ0 − Γ))] and the single exponential) fitted as `shakerd
/// analyze` fits a rig's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TauOfGamma {
    /// The variant.
    pub variant: Point,
    /// Indices into the points table, in order of Γ.
    pub points: Vec<usize>,
    /// The fits, if at least 4 points have a ⟨τ⟩ and an error (as for ⟨τ⟩(N)).
    pub fits: Option<analysis::lifetime::LifetimeFits>,
    /// Why there is no fit.
    pub note: Option<String>,
    /// Points left out of the fit, and why (no run absorbed: only a lower bound on ⟨τ⟩).
    pub left_out: Vec<String>,
}

/// ⟨τ⟩(N) of one variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TauOfN {
    /// The variant (grid point without `n`).
    pub variant: Point,
    /// Indices into the points table, in order of N.
    pub points: Vec<usize>,
    /// The points fitted: ⟨τ⟩ is the censored maximum-likelihood mean (the plain mean
    /// when every run absorbed), its error σ_τ/√N_r as in the paper when no run was
    /// censored, τ̂/√k otherwise.
    pub fitted: Vec<analysis::sweep::TauOfNPoint>,
    /// The double-exponential fit, if it could be made.
    pub fit: Option<analysis::sweep::TauOfNFit>,
    /// Why there is no fit.
    pub note: Option<String>,
}

/// The nucleus protocol at one grid point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NucleusPoint {
    /// The grid point.
    pub point: Point,
    /// Number of grains.
    pub n: f64,
    /// Nucleus radius, σ.
    pub radius: f64,
    /// Realizations.
    pub runs: usize,
    /// Realizations that reached the absorbing state within t_max.
    pub absorbed: usize,
    /// λ = absorbed / runs: a run still undecided at t_max counts as failed.
    pub lambda: f64,
    /// Runs neither absorbed nor dissolved at t_max (the program's `undecided` output, if
    /// it gives one).
    pub undecided: usize,
    /// λ over the decided runs, absorbed / (runs − undecided); `None` if none decided.
    pub lambda_decided: Option<f64>,
    /// Mean number of grains seeded in the nucleus.
    pub nucleus_grains: f64,
    /// Box side along x, σ.
    pub lx: f64,
    /// Box side along y, σ.
    pub ly: f64,
    /// Fraction of the (periodic) box's area the nucleus covers: πR²/(L_x L_y) while the
    /// disc fits, the disc clipped by the box beyond.
    pub area_fraction: f64,
}

/// λ(R) of one variant and its tanh fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LambdaOfR {
    /// The variant (grid point without `radius`).
    pub variant: Point,
    /// Number of grains.
    pub n: f64,
    /// Indices into the points table, in order of R.
    pub points: Vec<usize>,
    /// The fit of λ(R) = ½[tanh((R − R_c)/Δ) + 1], if the data bracket a transition.
    pub fit: Option<analysis::sweep::TanhFit>,
    /// Area fraction the critical nucleus covers (the paper: 90 % at N = 6000).
    pub critical_area_fraction: Option<f64>,
    /// Why there is no fit.
    pub note: Option<String>,
    /// The same fit over the decided runs only (undecided runs left out).
    pub fit_decided: Option<analysis::sweep::TanhFit>,
    /// Why there is no fit over the decided runs.
    pub note_decided: Option<String>,
}

/// R_c(N) of one variant (grid point without `radius` and `n`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RcOfN {
    /// The variant.
    pub variant: Point,
    /// (N, R_c σ, standard error σ) in order of N.
    pub points: Vec<(f64, f64, Option<f64>)>,
}

/// Mean and standard deviation of one numeric output over the realizations of a point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Figure {
    /// Realizations that reported it.
    pub count: usize,
    /// Mean.
    pub mean: f64,
    /// Standard deviation (n − 1), `None` for one value.
    pub std: Option<f64>,
}

/// Any other protocol at one grid point: its numeric outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenericPoint {
    /// The grid point.
    pub point: Point,
    /// Realizations.
    pub runs: usize,
    /// Numeric output fields (dotted paths to one level of nesting; booleans as 0/1).
    pub figures: BTreeMap<String, Figure>,
}

/// The tables of one protocol.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Tables {
    /// Homogeneous runs: per point, and ⟨τ⟩(N) per variant.
    Homogeneous {
        /// Per grid point.
        points: Vec<HomogeneousPoint>,
        /// Per variant.
        variants: Vec<TauOfN>,
        /// ⟨τ⟩(Γ) per variant without `amplitude`, when the grid moves it.
        #[serde(default)]
        tau_of_gamma: Vec<TauOfGamma>,
    },
    /// Seeded nuclei: λ per point, λ(R) per variant, R_c(N).
    Nucleus {
        /// Per grid point.
        points: Vec<NucleusPoint>,
        /// Per variant.
        variants: Vec<LambdaOfR>,
        /// R_c against N per variant without n.
        rc_of_n: Vec<RcOfN>,
    },
    /// The simulated rig under the PID: per point, and ⟨τ⟩(Γ) per variant without
    /// `control.setpoint`.
    ClosedLoop {
        /// Per grid point.
        points: Vec<ClosedLoopPoint>,
        /// ⟨τ⟩(Γ) per variant, Γ as measured.
        tau_of_gamma: Vec<TauOfGamma>,
    },
    /// Any other protocol.
    Generic {
        /// Per grid point.
        points: Vec<GenericPoint>,
    },
}

/// What `collect` found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Collected {
    /// Campaign name.
    pub name: String,
    /// Protocol.
    pub protocol: Protocol,
    /// Campaign fingerprint.
    pub fingerprint: String,
    /// Tasks in all.
    pub tasks: usize,
    /// Tasks with a result.
    pub results: usize,
    /// Tasks without one.
    pub missing: Vec<usize>,
    /// The tables.
    pub tables: Tables,
}

/// Read every result of the campaign (in parallel) and build its tables.
pub fn collect(store: &Store, meta: &Meta) -> Result<Collected, CampaignError> {
    let ids = store.done_ids()?;
    let read: Vec<Result<Option<TaskResult>, CampaignError>> =
        ids.par_iter().map(|&id| store.result(meta, id)).collect();
    let mut results = Vec::with_capacity(read.len());
    for r in read {
        if let Some(r) = r? {
            if r.task.id < meta.tasks {
                results.push(r);
            }
        }
    }
    results.sort_by_key(|r| r.task.id);
    let have: std::collections::BTreeSet<usize> = results.iter().map(|r| r.task.id).collect();
    let missing = (0..meta.tasks).filter(|id| !have.contains(id)).collect();
    let tables = match meta.protocol {
        Protocol::Homogeneous => homogeneous(&results)?,
        Protocol::Nucleus => nucleus(&results)?,
        Protocol::ClosedLoop => closed_loop::closed_loop(&results)?,
        _ => generic(&results),
    };
    Ok(Collected {
        name: meta.name.clone(),
        protocol: meta.protocol,
        fingerprint: meta.fingerprint.clone(),
        tasks: meta.tasks,
        results: results.len(),
        missing,
        tables,
    })
}

/// Results grouped by grid point, in task order.
fn by_point(results: &[TaskResult]) -> Vec<(Point, Vec<&TaskResult>)> {
    let mut groups: Vec<(Point, Vec<&TaskResult>)> = Vec::new();
    let mut index: BTreeMap<String, usize> = BTreeMap::new();
    for r in results {
        let key = serde_json::to_string(&r.task.point).unwrap_or_default();
        let k = *index.entry(key).or_insert_with(|| {
            groups.push((r.task.point.clone(), Vec::new()));
            groups.len() - 1
        });
        groups[k].1.push(r);
    }
    groups
}

/// Variants: points without `key`, each with the indices of its points.
fn variants(points: &[&Point], key: &str) -> Vec<(Point, Vec<usize>)> {
    let mut out: Vec<(Point, Vec<usize>)> = Vec::new();
    for (i, p) in points.iter().enumerate() {
        let mut v = (*p).clone();
        v.remove(key);
        match out.iter_mut().find(|(w, _)| *w == v) {
            Some((_, ix)) => ix.push(i),
            None => out.push((v, vec![i])),
        }
    }
    out
}

fn bad_output(r: &TaskResult, what: &str) -> CampaignError {
    CampaignError::Other(format!(
        "result of task {} ({}): {what}",
        r.task.id,
        point_label(&r.task.point)
    ))
}

fn param_number(r: &TaskResult, key: &str) -> Option<f64> {
    r.task.params.get(key).and_then(crate::spec::as_number)
}

fn homogeneous(results: &[TaskResult]) -> Result<Tables, CampaignError> {
    let mut points = Vec::new();
    for (point, rs) in by_point(results) {
        let n = param_number(rs[0], "n").ok_or_else(|| bad_output(rs[0], "params without n"))?;
        let t_max = rs[0]
            .task
            .settings
            .get("t_max")
            .copied()
            .unwrap_or(f64::NAN);
        let (mut taus, mut censored) = (Vec::new(), Vec::new());
        for r in &rs {
            let t_end = r.output["t_end"]
                .as_f64()
                .ok_or_else(|| bad_output(r, "output without t_end"))?;
            match r.output["tau"].as_f64() {
                Some(tau) => taus.push(tau),
                None => censored.push(t_end),
            }
        }
        // The paper's fit belongs to its geometry: bi-parabolic drive in a 100σ × 100σ box.
        let paper_geometry = rs[0].task.params.get("drive").and_then(|d| d.as_str())
            == Some("biparabolic")
            && param_number(rs[0], "lx") == Some(100.0)
            && param_number(rs[0], "ly") == Some(100.0);
        let stats = analysis::sweep::censored_times(&taus, &censored)
            .map_err(|e| bad_output(rs[0], &format!("at this point: {e}")))?;
        points.push(HomogeneousPoint {
            stats,
            paper_tau: paper_geometry.then(|| analysis::sweep::TauOfNLaw::PAPER.tau(n)),
            gamma: rs[0].output["gamma"].as_f64(),
            point,
            n,
            t_max,
            taus,
            censored,
        });
    }
    let refs: Vec<&Point> = points.iter().map(|p| &p.point).collect();
    let mut out = Vec::new();
    for (variant, mut ix) in variants(&refs, "n") {
        ix.sort_by(|&a, &b| points[a].n.total_cmp(&points[b].n));
        let fitted: Vec<analysis::sweep::TauOfNPoint> = ix
            .iter()
            .filter_map(|&i| {
                let (mean_tau, std_error) = fitted_tau(&points[i].stats)?;
                Some(analysis::sweep::TauOfNPoint {
                    n: points[i].n,
                    mean_tau,
                    std_error,
                })
            })
            .collect();
        let (fit, note) = match analysis::sweep::fit_tau_of_n(&fitted) {
            Ok(f) => (Some(f), None),
            Err(e) => (None, Some(e.to_string())),
        };
        out.push(TauOfN {
            variant,
            points: ix,
            fitted,
            fit,
            note,
        });
    }
    let tau_of_gamma = tau_of_gamma(&points);
    Ok(Tables::Homogeneous {
        points,
        variants: out,
        tau_of_gamma,
    })
}

/// ⟨τ⟩ and its error as the fits take them: the censored maximum-likelihood mean (the
/// plain mean when every run absorbed), with σ_τ/√N_r when no run was censored, τ̂/√k
/// otherwise.
fn fitted_tau(st: &analysis::sweep::CensoredTimes) -> Option<(f64, f64)> {
    let err = if st.absorbed == st.runs {
        st.std_error_absorbed
    } else {
        st.mle_std_error
    };
    Some((st.mle_mean?, err?))
}

/// ⟨τ⟩(Γ) per variant without `amplitude`, for the variants with at least two Γ.
fn tau_of_gamma(points: &[HomogeneousPoint]) -> Vec<TauOfGamma> {
    let refs: Vec<&Point> = points.iter().map(|p| &p.point).collect();
    let (with_gamma, without): (Vec<_>, Vec<_>) = variants(&refs, "amplitude")
        .into_iter()
        .filter(|(_, ix)| ix.len() >= 2)
        .partition(|(_, ix)| ix.iter().all(|&i| points[i].gamma.is_some()));
    let older = without.into_iter().map(|(variant, points)| TauOfGamma {
        variant,
        points,
        fits: None,
        note: Some("results without Γ in their output (an older program): no ⟨τ⟩(Γ)".into()),
        left_out: Vec::new(),
    });
    let fitted = fit_tau_of_gamma(
        with_gamma,
        |i| points[i].gamma.unwrap_or(f64::NAN),
        |i| fitted_tau(&points[i].stats),
        |i| {
            let st = &points[i].stats;
            format!(
                "{} of {} absorbed, ⟨τ⟩ > {} T",
                st.absorbed,
                st.runs,
                num(st.lower_bound_95, 0)
            )
        },
    );
    older.chain(fitted).collect()
}

/// The experiment's laws fitted to ⟨τ⟩(Γ) of each variant with at least two points: Γ of
/// point `i` is `gamma(i)`, its ⟨τ⟩ and standard error `tau(i)` (`None`: only a bound,
/// which `bound(i)` words, and the point is left out of the fit).
fn fit_tau_of_gamma(
    variants: Vec<(Point, Vec<usize>)>,
    gamma: impl Fn(usize) -> f64,
    tau: impl Fn(usize) -> Option<(f64, f64)>,
    bound: impl Fn(usize) -> String,
) -> Vec<TauOfGamma> {
    let mut out = Vec::new();
    for (variant, mut ix) in variants {
        if ix.len() < 2 {
            continue;
        }
        ix.sort_by(|&a, &b| gamma(a).total_cmp(&gamma(b)));
        let fitted: Vec<analysis::lifetime::LifetimePoint> = ix
            .iter()
            .filter_map(|&i| {
                let (mean_tau, std_error) = tau(i)?;
                Some(analysis::lifetime::LifetimePoint {
                    gamma: gamma(i),
                    mean_tau,
                    std_error,
                })
            })
            .collect();
        let left_out = ix
            .iter()
            .filter(|&&i| tau(i).is_none())
            .map(|&i| format!("Γ = {:.4}: {}", gamma(i), bound(i)))
            .collect();
        let (fits, note) = match analysis::lifetime::fit_lifetime(&fitted) {
            Ok(f) => (Some(f), None),
            Err(e) => (None, Some(e.to_string())),
        };
        out.push(TauOfGamma {
            variant,
            points: ix,
            fits,
            note,
            left_out,
        });
    }
    out
}

fn nucleus(results: &[TaskResult]) -> Result<Tables, CampaignError> {
    let mut points = Vec::new();
    for (point, rs) in by_point(results) {
        let n = param_number(rs[0], "n").ok_or_else(|| bad_output(rs[0], "params without n"))?;
        let radius = rs[0]
            .task
            .settings
            .get("radius")
            .copied()
            .unwrap_or(f64::NAN);
        let lx = param_number(rs[0], "lx").unwrap_or(f64::NAN);
        let ly = param_number(rs[0], "ly").unwrap_or(f64::NAN);
        let mut absorbed = 0;
        let mut undecided = 0;
        let mut grains = 0.0;
        for r in &rs {
            if r.output.get("t_end").is_none() {
                return Err(bad_output(r, "output without t_end"));
            }
            if r.output["tau"].as_f64().is_some() {
                absorbed += 1;
            } else if r.output["undecided"].as_bool() == Some(true) {
                undecided += 1;
            }
            grains += r.output["nucleus_grains"].as_f64().unwrap_or(0.0);
        }
        let runs = rs.len();
        points.push(NucleusPoint {
            point,
            n,
            radius,
            runs,
            absorbed,
            lambda: absorbed as f64 / runs as f64,
            undecided,
            lambda_decided: (runs > undecided).then(|| absorbed as f64 / (runs - undecided) as f64),
            nucleus_grains: grains / runs as f64,
            lx,
            ly,
            area_fraction: analysis::sweep::covered_area_fraction(radius, lx, ly),
        });
    }
    let refs: Vec<&Point> = points.iter().map(|p| &p.point).collect();
    let mut lambdas = Vec::new();
    for (variant, mut ix) in variants(&refs, "radius") {
        ix.sort_by(|&a, &b| points[a].radius.total_cmp(&points[b].radius));
        let fit_of = |decided_only: bool| {
            let data: Vec<analysis::sweep::TanhPoint> = ix
                .iter()
                .map(|&i| analysis::sweep::TanhPoint {
                    radius: points[i].radius,
                    absorbed: points[i].absorbed,
                    runs: points[i].runs - if decided_only { points[i].undecided } else { 0 },
                })
                .filter(|p| p.runs > 0)
                .collect();
            match analysis::sweep::fit_tanh(&data) {
                Ok(f) => (Some(f), None),
                Err(e) => (None, Some(e.to_string())),
            }
        };
        let (fit, note) = fit_of(false);
        let (fit_decided, note_decided) = fit_of(true);
        let p0 = &points[ix[0]];
        let (lx, ly) = (p0.lx, p0.ly);
        let critical_area_fraction = fit
            .as_ref()
            .map(|f| analysis::sweep::covered_area_fraction(f.r_c.value, lx, ly));
        lambdas.push(LambdaOfR {
            variant,
            n: p0.n,
            points: ix,
            fit,
            critical_area_fraction,
            note,
            fit_decided,
            note_decided,
        });
    }
    let mut rc: Vec<RcOfN> = Vec::new();
    for l in &lambdas {
        let Some(f) = &l.fit else { continue };
        let mut v = l.variant.clone();
        v.remove("n");
        let entry = (l.n, f.r_c.value, f.r_c.sigma);
        match rc.iter_mut().find(|r| r.variant == v) {
            Some(r) => r.points.push(entry),
            None => rc.push(RcOfN {
                variant: v,
                points: vec![entry],
            }),
        }
    }
    for r in &mut rc {
        r.points.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    Ok(Tables::Nucleus {
        points,
        variants: lambdas,
        rc_of_n: rc,
    })
}

/// Numeric fields of a JSON object, one level of nesting deep.
fn numbers(v: &serde_json::Value, prefix: &str, depth: usize, out: &mut BTreeMap<String, f64>) {
    let Some(obj) = v.as_object() else { return };
    for (k, x) in obj {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match x {
            serde_json::Value::Number(n) => {
                if let Some(f) = n.as_f64() {
                    out.insert(key, f);
                }
            }
            serde_json::Value::Bool(b) => {
                out.insert(key, f64::from(u8::from(*b)));
            }
            serde_json::Value::Object(_) if depth > 0 => numbers(x, &key, depth - 1, out),
            _ => {}
        }
    }
}

/// Mean and standard deviation of every numeric output of the realizations `rs`.
fn figures(rs: &[&TaskResult]) -> BTreeMap<String, Figure> {
    let mut values: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for r in rs {
        let mut m = BTreeMap::new();
        numbers(&r.output, "", 1, &mut m);
        for (k, v) in m {
            values.entry(k).or_default().push(v);
        }
    }
    values
        .into_iter()
        .map(|(k, xs)| {
            let n = xs.len();
            let mean = xs.iter().sum::<f64>() / n as f64;
            let std = (n > 1).then(|| {
                (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
            });
            (
                k,
                Figure {
                    count: n,
                    mean,
                    std,
                },
            )
        })
        .collect()
}

fn generic(results: &[TaskResult]) -> Tables {
    let points = by_point(results)
        .into_iter()
        .map(|(point, rs)| GenericPoint {
            figures: figures(&rs),
            point,
            runs: rs.len(),
        })
        .collect();
    Tables::Generic { points }
}

fn label(p: &Point) -> String {
    if p.is_empty() {
        "all".into()
    } else {
        point_label(p)
    }
}

fn num(x: Option<f64>, prec: usize) -> String {
    match x {
        Some(v) if v.is_finite() => format!("{v:.prec$}"),
        _ => "—".into(),
    }
}

/// The ⟨τ⟩(Γ) fits, or why there are none, one line each.
fn write_tau_of_gamma(s: &mut String, tau_of_gamma: &[TauOfGamma]) {
    for v in tau_of_gamma {
        for l in &v.left_out {
            let _ = writeln!(
                s,
                "⟨τ⟩(Γ) [{}]: left out of the fit: {l}",
                label(&v.variant)
            );
        }
        let Some(fits) = &v.fits else {
            let _ = writeln!(
                s,
                "⟨τ⟩(Γ) [{}]: no fit: {}",
                label(&v.variant),
                v.note.as_deref().unwrap_or("?")
            );
            continue;
        };
        for (name, fit) in [
            ("exp[a + exp(c(Γ0 − Γ))]", &fits.double_exponential),
            ("a + exp(c(Γ0 − Γ))", &fits.single_exponential),
        ] {
            let Some(f) = fit else { continue };
            let ps: Vec<String> = f
                .params
                .iter()
                .map(|p| {
                    format!(
                        "{} = {} ± {}",
                        p.name,
                        num(Some(p.value), 3),
                        num(p.sigma, 3)
                    )
                })
                .collect();
            let _ = writeln!(
                s,
                "⟨τ⟩(Γ) [{}] {name}: {}, χ²/ν = {}",
                label(&v.variant),
                ps.join(", "),
                num(f.reduced_chi2, 2)
            );
        }
        for n in &fits.notes {
            let _ = writeln!(s, "⟨τ⟩(Γ) [{}]: {n}", label(&v.variant));
        }
    }
}

/// The tables as text.
pub fn text(c: &Collected) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "campaign {} ({}): {} of {} tasks have a result",
        c.name, c.protocol, c.results, c.tasks
    );
    if !c.missing.is_empty() {
        let _ = writeln!(
            s,
            "missing: {} tasks (see `campaign status`)",
            c.missing.len()
        );
    }
    match &c.tables {
        Tables::Homogeneous {
            points,
            variants,
            tau_of_gamma,
        } => {
            let _ = writeln!(
                s,
                "\n{:<34} {:>6} {:>9} {:>9} {:>9} {:>9} {:>10} {:>8} {:>9}",
                "point",
                "runs",
                "absorbed",
                "⟨τ⟩ abs",
                "σ_τ",
                "s.e.",
                "τ̂ (cens.)",
                "σ/⟨τ⟩",
                "paper"
            );
            for p in points {
                let st = &p.stats;
                let _ = writeln!(
                    s,
                    "{:<34} {:>6} {:>9} {:>9} {:>9} {:>9} {:>10} {:>8} {:>9}",
                    label(&p.point),
                    st.runs,
                    st.absorbed,
                    num(st.mean_absorbed, 1),
                    num(st.std_absorbed, 1),
                    num(st.std_error_absorbed, 1),
                    match st.mle_mean {
                        Some(m) => format!("{m:.1}"),
                        None => format!("> {:.0}", st.lower_bound_95.unwrap_or(f64::NAN)),
                    },
                    num(st.sigma_over_mean, 2),
                    num(p.paper_tau, 1),
                );
            }
            for v in variants {
                match (&v.fit, &v.note) {
                    (Some(f), _) => {
                        let _ = writeln!(
                            s,
                            "⟨τ⟩(N) [{}]: a = {} ± {}, c = {} ± {}, N0 = {} ± {} (paper 6.13 ± 0.02, 0.0394 ± 0.0007, 5127 ± 1)",
                            label(&v.variant),
                            num(Some(f.a.value), 3),
                            num(f.a.sigma, 3),
                            num(Some(f.c.value), 4),
                            num(f.c.sigma, 4),
                            num(Some(f.n0.value), 1),
                            num(f.n0.sigma, 1)
                        );
                    }
                    // A variant at a single N has no ⟨τ⟩(N) to speak of.
                    (None, _) if v.points.len() < 2 => {}
                    (None, note) => {
                        let _ = writeln!(
                            s,
                            "⟨τ⟩(N) [{}]: no fit: {}",
                            label(&v.variant),
                            note.as_deref().unwrap_or("?")
                        );
                    }
                }
            }
            write_tau_of_gamma(&mut s, tau_of_gamma);
        }
        Tables::Nucleus {
            points,
            variants,
            rc_of_n: _,
        } => {
            let _ = writeln!(
                s,
                "\n{:<34} {:>8} {:>6} {:>9} {:>9} {:>7} {:>9} {:>9}",
                "point", "R σ", "runs", "absorbed", "undecided", "λ", "λ decided", "area"
            );
            for p in points {
                let _ = writeln!(
                    s,
                    "{:<34} {:>8.2} {:>6} {:>9} {:>9} {:>7.3} {:>9} {:>9.3}",
                    label(&p.point),
                    p.radius,
                    p.runs,
                    p.absorbed,
                    p.undecided,
                    p.lambda,
                    num(p.lambda_decided, 3),
                    p.area_fraction
                );
            }
            for v in variants {
                for (what, fit, note) in [
                    ("λ(R)", &v.fit, &v.note),
                    ("λ(R), decided runs", &v.fit_decided, &v.note_decided),
                ] {
                    match (fit, note) {
                        (Some(f), _) => {
                            let _ = writeln!(
                                s,
                                "{what} [{}]: R_c = {} ± {} σ, Δ = {} ± {} σ, area fraction {}",
                                label(&v.variant),
                                num(Some(f.r_c.value), 2),
                                num(f.r_c.sigma, 2),
                                num(Some(f.delta.value), 2),
                                num(f.delta.sigma, 2),
                                num(
                                    v.points.first().map(|&i| {
                                        let p0 = &points[i];
                                        analysis::sweep::covered_area_fraction(
                                            f.r_c.value,
                                            p0.lx,
                                            p0.ly,
                                        )
                                    }),
                                    3
                                )
                            );
                        }
                        (None, note) => {
                            let _ = writeln!(
                                s,
                                "{what} [{}]: no fit: {}",
                                label(&v.variant),
                                note.as_deref().unwrap_or("?")
                            );
                        }
                    }
                }
            }
        }
        Tables::ClosedLoop {
            points,
            tau_of_gamma,
        } => {
            closed_loop::write_points(&mut s, points);
            write_tau_of_gamma(&mut s, tau_of_gamma);
        }
        Tables::Generic { points } => {
            for p in points {
                let _ = writeln!(s, "\n{} ({} runs)", label(&p.point), p.runs);
                for (k, f) in &p.figures {
                    let _ = writeln!(
                        s,
                        "  {k:<40} {:>14.6} ± {}",
                        f.mean,
                        f.std.map_or("—".to_string(), |x| format!("{x:.3e}"))
                    );
                }
            }
        }
    }
    s
}

/// Write the campaign's figures (PNG and SVG) into `dir`; returns the files written.
pub fn plot(c: &Collected, dir: &Path) -> Result<Vec<PathBuf>, CampaignError> {
    use analysis::plots::PlotFormat;
    use analysis::sweep_plots as sp;
    let formats = [PlotFormat::Png, PlotFormat::Svg];
    let fig = |e: analysis::plots::PlotError| CampaignError::Other(format!("plotting: {e}"));
    let mut written = Vec::new();
    match &c.tables {
        Tables::Homogeneous {
            points, variants, ..
        } => {
            let biparabolic = points.iter().any(|p| p.paper_tau.is_some());
            let series: Vec<sp::TauSeries> = variants
                .iter()
                .map(|v| sp::TauSeries {
                    label: label(&v.variant),
                    points: v.fitted.clone(),
                    lower_bounds: v
                        .points
                        .iter()
                        .filter_map(|&i| {
                            let st = &points[i].stats;
                            st.lower_bound_95
                                .filter(|_| st.mle_mean.is_none())
                                .map(|tau_min| sp::TauBound {
                                    n: points[i].n,
                                    tau_min,
                                })
                        })
                        .collect(),
                    fit: v.fit.as_ref().map(|f| f.law()),
                })
                .collect();
            let reference = biparabolic.then_some(analysis::sweep::TauOfNLaw::PAPER);
            let stem = format!("{}-tau-vs-n", c.name);
            written
                .extend(sp::plot_tau_vs_n(&series, reference, dir, &stem, &formats).map_err(fig)?);
            let sigma: Vec<sp::SigmaSeries> = variants
                .iter()
                .map(|v| sp::SigmaSeries {
                    label: label(&v.variant),
                    points: v
                        .points
                        .iter()
                        .filter_map(|&i| sp::SigmaPoint::from_censored(&points[i].stats))
                        .collect(),
                })
                .collect();
            let stem = format!("{}-sigma-vs-tau", c.name);
            written.extend(sp::plot_sigma_vs_mean(&sigma, dir, &stem, &formats).map_err(fig)?);
        }
        Tables::Nucleus {
            points,
            variants,
            rc_of_n,
        } => {
            let series: Vec<sp::LambdaSeries> = variants
                .iter()
                .map(|v| sp::LambdaSeries {
                    label: label(&v.variant),
                    points: v
                        .points
                        .iter()
                        .map(|&i| analysis::sweep::TanhPoint {
                            radius: points[i].radius,
                            absorbed: points[i].absorbed,
                            runs: points[i].runs,
                        })
                        .collect(),
                    fit: v.fit.as_ref().map(|f| f.law()),
                })
                .collect();
            let stem = format!("{}-lambda-vs-r", c.name);
            written.extend(sp::plot_lambda_vs_r(&series, dir, &stem, &formats).map_err(fig)?);
            let rc: Vec<sp::CriticalRadiusSeries> = rc_of_n
                .iter()
                .map(|r| sp::CriticalRadiusSeries {
                    label: label(&r.variant),
                    points: r
                        .points
                        .iter()
                        .map(|&(n, r_c, sigma)| sp::CriticalRadiusPoint { n, r_c, sigma })
                        .collect(),
                })
                .collect();
            let stem = format!("{}-rc-vs-n", c.name);
            written.extend(sp::plot_critical_radius(&rc, dir, &stem, &formats).map_err(fig)?);
        }
        Tables::ClosedLoop { .. } | Tables::Generic { .. } => {}
    }
    Ok(written)
}
