//! The campaign file: what to run, on which base parameters, over which grid.
//!
//! ```toml
//! name = "paper-md-tau-of-n"      # names the Slurm jobs and the figures
//! protocol = "homogeneous"        # see [`Protocol`]
//! params = "paper-md"             # a named set, or a TOML file relative to this file
//! realizations = 8                # per grid point; realization r uses seed + r
//! seed = 1
//!
//! [settings]                      # the protocol's own settings (see Protocol::settings)
//! t_max = 20000                   # periods T
//!
//! [grid]                          # every combination is a point; keys are settings or params
//! n = [4800, 5000, 5100, 5128, 5150]
//! "grain.alpha_t" = [0.87, 0.3]   # dotted keys reach into tables of the params
//! "grain.mu_s,wall.mu_s" = [0.16, 0.3]  # keys joined by commas take the same value
//! # radius = "40:70:5"            # a range start:stop:step, inclusive
//!
//! [resources]                     # hints for the executors
//! time_limit = "24:00:00"         # Slurm --time of each task
//! memory = "1G"                   # Slurm --mem
//! checkpoint_every = 1000         # periods between checkpoints of a long realization
//! ```
//!
//! Unknown keys anywhere are errors; so are empty grids, empty lists and malformed ranges.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::CampaignError;

/// The simulation protocol every task of a campaign runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Protocol {
    /// MD from a homogeneous random state until absorbed or `t_max` periods (paper Sec. III.B).
    Homogeneous,
    /// MD with a seeded absorbing nucleus of `radius` σ, until absorbed or `t_max` (Sec. III.C).
    Nucleus,
    /// MD of one grain: the periodic in-phase orbit (Sec. III.A).
    FixedPoint,
    /// The simulated rig at constant drive voltage for `duration` s.
    OpenLoop,
    /// `shakerd run` on the simulated rig: the PID holding Γ for `duration` s.
    ClosedLoop,
    /// The continuous model from the fluid state with noise (Sec. V).
    GlRun,
    /// The continuous model's critical nucleus radius at one ε (Sec. V).
    GlNucleus,
}

/// One protocol setting: its name, unit, and default.
#[derive(Debug, Clone, Copy)]
pub struct Setting {
    /// Key in `[settings]` or `[grid]`.
    pub name: &'static str,
    /// What it is and its unit.
    pub doc: &'static str,
    /// What happens when the campaign does not give it.
    pub default: SettingDefault,
}

/// The default of a [`Setting`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SettingDefault {
    /// The campaign must give it.
    Required,
    /// This value.
    Value(f64),
    /// Left out: the protocol uses what its parameters say.
    Unset,
}

const fn setting(name: &'static str, doc: &'static str, default: Option<f64>) -> Setting {
    let default = match default {
        Some(v) => SettingDefault::Value(v),
        None => SettingDefault::Required,
    };
    Setting { name, doc, default }
}

impl Protocol {
    /// The name used in campaign files.
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Homogeneous => "homogeneous",
            Protocol::Nucleus => "nucleus",
            Protocol::FixedPoint => "fixed-point",
            Protocol::OpenLoop => "open-loop",
            Protocol::ClosedLoop => "closed-loop",
            Protocol::GlRun => "gl-run",
            Protocol::GlNucleus => "gl-nucleus",
        }
    }

    /// The protocol's settings (all numbers).
    pub fn settings(self) -> &'static [Setting] {
        const HOMOGENEOUS: &[Setting] = &[setting(
            "t_max",
            "time limit of a realization, periods T",
            Some(20000.0),
        )];
        const NUCLEUS: &[Setting] = &[
            setting(
                "t_max",
                "time limit t_nucl of a realization, periods T",
                Some(1400.0),
            ),
            setting("radius", "radius of the seeded nucleus, σ", None),
        ];
        const FIXED_POINT: &[Setting] = &[
            setting(
                "max_periods",
                "period budget of the search, per start",
                Some(5000.0),
            ),
            setting("tol", "convergence tolerance on (height, v_z)", Some(1e-10)),
            setting(
                "starts",
                "initial states (one at rest mid-gap, the rest random from the seed)",
                Some(16.0),
            ),
        ];
        const OPEN_LOOP: &[Setting] = &[
            setting("duration", "device time, s", Some(60.0)),
            Setting {
                name: "amplitude",
                doc: "drive amplitude V_s, V peak (default: the config's)",
                default: SettingDefault::Unset,
            },
        ];
        const CLOSED_LOOP: &[Setting] = &[setting("duration", "device time, s", Some(60.0))];
        const GL_RUN: &[Setting] = &[
            setting("t_max", "time limit of a realization, GL time units", None),
            setting(
                "sample_every",
                "time between samples, GL time units",
                Some(1.0),
            ),
        ];
        const GL_NUCLEUS: &[Setting] = &[
            setting("eps", "bifurcation parameter ε", None),
            setting(
                "t_max",
                "time limit of a probe, GL time units",
                Some(3000.0),
            ),
            setting("tol", "bisection tolerance on R, box sides", Some(0.005)),
        ];
        match self {
            Protocol::Homogeneous => HOMOGENEOUS,
            Protocol::Nucleus => NUCLEUS,
            Protocol::FixedPoint => FIXED_POINT,
            Protocol::OpenLoop => OPEN_LOOP,
            Protocol::ClosedLoop => CLOSED_LOOP,
            Protocol::GlRun => GL_RUN,
            Protocol::GlNucleus => GL_NUCLEUS,
        }
    }
}

impl std::fmt::Display for Protocol {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Resource hints for the executors.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Resources {
    /// Time limit of one task, Slurm's `--time` syntax (e.g. `"2:00:00"`, `"1-00:00:00"`).
    pub time_limit: Option<String>,
    /// Memory of one task, Slurm's `--mem` syntax (e.g. `"2G"`).
    pub memory: Option<String>,
    /// Periods between two checkpoints of a long MD realization (default 1000).
    pub checkpoint_every: Option<u64>,
}

/// The campaign file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignFile {
    /// Name of the campaign (letters, digits, `-`, `_`, `.`).
    pub name: String,
    /// Free text.
    #[serde(default)]
    pub description: Option<String>,
    /// The protocol of every task.
    pub protocol: Protocol,
    /// Base parameters: a name the running program knows (`paper-md`, `experiment`, `sim`,
    /// `gl`) or a TOML file, relative to the campaign file.
    pub params: String,
    /// Realizations per grid point (default 1).
    #[serde(default = "one")]
    pub realizations: usize,
    /// Base seed: realization r of every point uses `seed + r` (default 1).
    #[serde(default = "one_u64")]
    pub seed: u64,
    /// The protocol's settings.
    #[serde(default)]
    pub settings: toml::Table,
    /// Grid of overrides: key → value, list or `"start:stop:step"` range.
    #[serde(default)]
    pub grid: toml::Table,
    /// Resource hints.
    #[serde(default)]
    pub resources: Resources,
}

fn one() -> usize {
    1
}
fn one_u64() -> u64 {
    1
}

/// A parsed, checked campaign file.
#[derive(Debug, Clone, PartialEq)]
pub struct Campaign {
    /// The file's content.
    pub file: CampaignFile,
    /// Where it was read from.
    pub path: PathBuf,
    /// The grid, each key with its values in order.
    pub axes: Vec<(String, Vec<toml::Value>)>,
}

impl Campaign {
    /// Read and check a campaign file.
    pub fn load(path: &Path) -> Result<Self, CampaignError> {
        let text = std::fs::read_to_string(path).map_err(|e| CampaignError::io(path, e))?;
        Self::parse(&text, path)
    }

    /// Parse and check campaign text read from `path`.
    pub fn parse(text: &str, path: &Path) -> Result<Self, CampaignError> {
        let bad = |m: String| CampaignError::Spec {
            path: path.to_path_buf(),
            message: m,
        };
        let file: CampaignFile = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
        if file.name.is_empty()
            || !file
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        {
            return Err(bad(format!(
                "name {:?}: use letters, digits, '-', '_' or '.' (it names Slurm jobs and files)",
                file.name
            )));
        }
        if file.realizations == 0 {
            return Err(bad("realizations must be at least 1".into()));
        }
        if file.resources.checkpoint_every == Some(0) {
            return Err(bad(
                "resources.checkpoint_every must be at least 1 period".into()
            ));
        }
        let known: Vec<&str> = file.protocol.settings().iter().map(|s| s.name).collect();
        for (k, v) in &file.settings {
            if !known.contains(&k.as_str()) {
                return Err(bad(format!(
                    "settings.{k}: protocol {} has no such setting (it has: {})",
                    file.protocol,
                    known.join(", ")
                )));
            }
            if as_number(v).is_none() {
                return Err(bad(format!("settings.{k}: want a number, got {v}")));
            }
        }
        if file.grid.is_empty() {
            return Err(bad(
                "the grid is empty: give at least one key, e.g. `n = [5000]` for a single point"
                    .into(),
            ));
        }
        let mut axes = Vec::new();
        for (k, v) in &file.grid {
            let values = grid_values(v).map_err(|m| bad(format!("grid.{k}: {m}")))?;
            if known.contains(&k.as_str()) {
                if let Some(x) = values.iter().find(|x| as_number(x).is_none()) {
                    return Err(bad(format!("grid.{k}: a setting wants numbers, got {x}")));
                }
                if file.settings.contains_key(k) {
                    return Err(bad(format!(
                        "{k} is both in [settings] and in [grid]: keep one"
                    )));
                }
            }
            axes.push((k.clone(), values));
        }
        for s in file.protocol.settings() {
            if s.default == SettingDefault::Required
                && !file.settings.contains_key(s.name)
                && !file.grid.contains_key(s.name)
            {
                return Err(bad(format!(
                    "protocol {} needs `{}` ({}) in [settings] or [grid]",
                    file.protocol, s.name, s.doc
                )));
            }
        }
        Ok(Campaign {
            file,
            path: path.to_path_buf(),
            axes,
        })
    }

    /// Grid points, in order: the product of the axes (sorted by key, the last key varying
    /// fastest).
    pub fn points(&self) -> Vec<BTreeMap<String, toml::Value>> {
        let mut points = vec![BTreeMap::new()];
        for (k, values) in &self.axes {
            let mut next = Vec::with_capacity(points.len() * values.len());
            for p in &points {
                for v in values {
                    let mut q = p.clone();
                    q.insert(k.clone(), v.clone());
                    next.push(q);
                }
            }
            points = next;
        }
        points
    }

    /// The base-parameters argument, with a file path made relative to the campaign file's
    /// folder (a name without `/` and without `.toml` is passed on as it is).
    pub fn base_params(&self) -> String {
        let p = &self.file.params;
        if p.contains('/') || p.ends_with(".toml") {
            let base = self.path.parent().unwrap_or(Path::new("."));
            let joined = base.join(p);
            joined.to_string_lossy().into_owned()
        } else {
            p.clone()
        }
    }
}

/// A number from a TOML integer or float.
pub fn as_number(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Integer(i) => Some(*i as f64),
        toml::Value::Float(x) => Some(*x),
        _ => None,
    }
}

/// The values of one grid key: a list, a `"start:stop:step"` range or a single value.
fn grid_values(v: &toml::Value) -> Result<Vec<toml::Value>, String> {
    match v {
        toml::Value::Array(a) => {
            if a.is_empty() {
                return Err("the list is empty".into());
            }
            if let Some(x) = a
                .iter()
                .find(|x| matches!(x, toml::Value::Array(_) | toml::Value::Table(_)))
            {
                return Err(format!(
                    "values must be numbers, strings or booleans, got {x}"
                ));
            }
            Ok(a.clone())
        }
        toml::Value::String(s) if s.contains(':') => parse_range(s),
        toml::Value::Table(_) => Err("want a list, a range \"start:stop:step\" or a value".into()),
        other => Ok(vec![other.clone()]),
    }
}

/// `"start:stop:step"`, inclusive of `stop` (to 1e-9 of a step); integers stay integers.
pub fn parse_range(s: &str) -> Result<Vec<toml::Value>, String> {
    let bad = || format!("bad range {s:?}: want start:stop:step with step > 0 and stop >= start");
    let parts: Vec<&str> = s.split(':').map(str::trim).collect();
    let [a, b, d] = parts[..] else {
        return Err(bad());
    };
    if let (Ok(a), Ok(b), Ok(d)) = (a.parse::<i64>(), b.parse::<i64>(), d.parse::<i64>()) {
        if d <= 0 || b < a {
            return Err(bad());
        }
        let n = (b - a) / d + 1;
        if n > 100_000 {
            return Err(format!("range {s:?} has {n} values (at most 100000)"));
        }
        return Ok((0..n).map(|k| toml::Value::Integer(a + k * d)).collect());
    }
    let (Ok(a), Ok(b), Ok(d)) = (a.parse::<f64>(), b.parse::<f64>(), d.parse::<f64>()) else {
        return Err(bad());
    };
    if !(a.is_finite() && b.is_finite() && d.is_finite() && d > 0.0 && b >= a) {
        return Err(bad());
    }
    let n = ((b - a) / d + 1e-9).floor();
    if n >= 100_000.0 {
        return Err(format!("range {s:?} has more than 100000 values"));
    }
    Ok((0..=n as usize)
        .map(|k| toml::Value::Float(a + k as f64 * d))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Campaign, CampaignError> {
        Campaign::parse(text, Path::new("c.toml"))
    }

    #[test]
    fn ranges_are_inclusive_and_keep_integers() {
        let r = parse_range("40:70:5").unwrap();
        assert_eq!(r.len(), 7);
        assert_eq!(r[6], toml::Value::Integer(70));
        let f = parse_range("0.1:0.3:0.1").unwrap();
        assert_eq!(f.len(), 3);
        assert!(parse_range("5:1:1").is_err());
        assert!(parse_range("1:5:0").is_err());
        assert!(parse_range("1:5").is_err());
    }

    #[test]
    fn the_grid_is_a_product_with_the_last_key_fastest() {
        let c = parse(
            "name = \"t\"\nprotocol = \"nucleus\"\nparams = \"paper-md\"\n[grid]\nn = [1, 2]\nradius = \"10:30:10\"\n",
        )
        .unwrap();
        let pts = c.points();
        assert_eq!(pts.len(), 6);
        assert_eq!(pts[1]["radius"], toml::Value::Integer(20));
        assert_eq!(pts[3]["n"], toml::Value::Integer(2));
    }

    #[test]
    fn bad_files_say_what_is_wrong() {
        let base = "name = \"t\"\nprotocol = \"homogeneous\"\nparams = \"paper-md\"\n";
        let e = parse(&format!("{base}colour = 1\n[grid]\nn = [1]\n")).unwrap_err();
        assert!(e.to_string().contains("unknown field `colour`"), "{e}");
        let e = parse(base).unwrap_err();
        assert!(e.to_string().contains("the grid is empty"), "{e}");
        let e = parse(&format!("{base}[grid]\nn = []\n")).unwrap_err();
        assert!(e.to_string().contains("grid.n: the list is empty"), "{e}");
        let e = parse(&format!("{base}[settings]\nradius = 3\n[grid]\nn = [1]\n")).unwrap_err();
        assert!(e.to_string().contains("settings.radius"), "{e}");
        let e =
            parse("name = \"t\"\nprotocol = \"nucleus\"\nparams = \"paper-md\"\n[grid]\nn = [1]\n")
                .unwrap_err();
        assert!(e.to_string().contains("needs `radius`"), "{e}");
        let e = parse(&format!("{base}realizations = 0\n[grid]\nn = [1]\n")).unwrap_err();
        assert!(e.to_string().contains("realizations"), "{e}");
    }
}
