//! Planning: the campaign file's grid expanded into the task table of a campaign directory.
//!
//! Each grid point's parameters are the base parameters (fully resolved by the runner) with
//! the point's params keys overridden; its settings are the protocol's defaults with the
//! `[settings]` and the point's settings keys applied. Every point is checked by the runner
//! before anything is written. Then one task per realization: task ids run over the points
//! in grid order, the realizations innermost; realization r has seed `seed + r` at every
//! point (common random numbers across the grid).
//!
//! The fingerprint is the SHA-256 of the task table, so planning the same file again into
//! the same directory is a no-op, and planning a different one there is refused.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use sha2::{Digest, Sha256};

use crate::spec::{as_number, Campaign, SettingDefault};
use crate::store::{short, write_atomic, Meta, Store, FORMAT};
use crate::task::{Runner, Task};
use crate::CampaignError;

/// What [`plan`] did.
#[derive(Debug, Clone, PartialEq)]
pub enum Planned {
    /// A new task table was written.
    New {
        /// Tasks in it.
        tasks: usize,
        /// Its fingerprint.
        fingerprint: String,
    },
    /// The directory holds this campaign already.
    Unchanged {
        /// Tasks in it.
        tasks: usize,
        /// Its fingerprint.
        fingerprint: String,
    },
}

/// Override `key` (dotted) in `table` with `value`; the key must exist and the value must
/// have its type (an integer where a float is wanted is converted).
pub fn apply_override(
    table: &mut toml::Table,
    key: &str,
    value: &toml::Value,
) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    let mut t = table;
    for (depth, part) in parts.iter().enumerate() {
        let here = parts[..depth].join(".");
        let where_ = if here.is_empty() {
            "the params".to_string()
        } else {
            format!("`{here}`")
        };
        let known = || t.keys().cloned().collect::<Vec<_>>().join(", ");
        if depth + 1 == parts.len() {
            let Some(old) = t.get(*part) else {
                return Err(format!(
                    "{where_} have no key `{part}` (they have: {})",
                    known()
                ));
            };
            let new = match (old, value) {
                (toml::Value::Float(_), toml::Value::Integer(i)) => toml::Value::Float(*i as f64),
                (toml::Value::Table(_), _) => {
                    return Err(format!("`{key}` is a table: override its keys one by one"))
                }
                (o, v) if o.same_type(v) => v.clone(),
                (o, v) => {
                    return Err(format!(
                        "`{key}` is a {} ({o}), not a {} ({v})",
                        o.type_str(),
                        v.type_str()
                    ))
                }
            };
            t.insert(part.to_string(), new);
            return Ok(());
        }
        let known_here = known();
        match t.get_mut(*part) {
            Some(toml::Value::Table(inner)) => t = inner,
            Some(_) => return Err(format!("`{}` is not a table", parts[..=depth].join("."))),
            None => {
                return Err(format!(
                    "{where_} have no key `{part}` (they have: {known_here})"
                ))
            }
        }
    }
    Err("empty key".into())
}

/// Expand `campaign` into its tasks (nothing written).
pub fn expand(campaign: &Campaign, runner: &dyn Runner) -> Result<Vec<Task>, CampaignError> {
    let path = &campaign.path;
    let file = &campaign.file;
    let protocol = file.protocol;
    let bad = |message: String| CampaignError::Params {
        path: path.clone(),
        message,
    };
    let base_name = campaign.base_params();
    let base = runner
        .resolve_params(protocol, &base_name)
        .map_err(|m| bad(format!("params = {:?}: {m}", file.params)))?;
    let setting_names: Vec<&str> = protocol.settings().iter().map(|s| s.name).collect();
    let mut base_settings = BTreeMap::new();
    for s in protocol.settings() {
        if let SettingDefault::Value(v) = s.default {
            base_settings.insert(s.name.to_string(), v);
        }
    }
    for (k, v) in &file.settings {
        base_settings.insert(k.clone(), as_number(v).unwrap_or(f64::NAN));
    }
    let mut tasks = Vec::new();
    for point in campaign.points() {
        let mut params = base.clone();
        let mut settings = base_settings.clone();
        for (k, v) in &point {
            if setting_names.contains(&k.as_str()) {
                settings.insert(k.clone(), as_number(v).unwrap_or(f64::NAN));
                continue;
            }
            // "a.x,b.x" sets several keys to the same value (one variant axis).
            for sub in k.split(',').map(str::trim) {
                if setting_names.contains(&sub) {
                    return Err(bad(format!(
                        "grid key `{k}`: the setting `{sub}` cannot share an axis with params keys"
                    )));
                }
                apply_override(&mut params, sub, v).map_err(|m| {
                    bad(format!(
                        "grid key `{sub}`: {m} (protocol {protocol}'s settings are: {})",
                        setting_names.join(", ")
                    ))
                })?;
            }
        }
        runner.check_params(protocol, &params).map_err(|m| {
            bad(format!(
                "at the grid point {}: {m}",
                crate::store::point_label(&point)
            ))
        })?;
        for r in 0..file.realizations {
            tasks.push(Task {
                id: tasks.len(),
                point: point.clone(),
                realization: r,
                seed: file.seed.wrapping_add(r as u64),
                settings: settings.clone(),
                params: params.clone(),
            });
        }
    }
    Ok(tasks)
}

/// The task table as written to `tasks.jsonl`, and its fingerprint.
fn table(campaign: &Campaign, tasks: &[Task]) -> Result<(Vec<u8>, String), CampaignError> {
    let mut out = Vec::new();
    for t in tasks {
        serde_json::to_writer(&mut out, t)
            .map_err(|e| CampaignError::Other(format!("encoding task {}: {e}", t.id)))?;
        out.push(b'\n');
    }
    let mut h = Sha256::new();
    h.update(campaign.file.protocol.name().as_bytes());
    h.update(b"\n");
    h.update(&out);
    let mut hex = String::with_capacity(64);
    for b in h.finalize() {
        let _ = write!(hex, "{b:02x}");
    }
    Ok((out, hex))
}

/// Plan `campaign` into `dir`: write the task table, or check that `dir` holds the same
/// campaign already.
pub fn plan(
    campaign: &Campaign,
    dir: &Path,
    runner: &dyn Runner,
) -> Result<Planned, CampaignError> {
    let tasks = expand(campaign, runner)?;
    let (bytes, fingerprint) = table(campaign, &tasks)?;
    let store = Store::at(dir);
    if store.meta_path().exists() {
        let meta = store.meta()?;
        if meta.fingerprint == fingerprint {
            return Ok(Planned::Unchanged {
                tasks: meta.tasks,
                fingerprint,
            });
        }
        return Err(CampaignError::store(
            &store.meta_path(),
            format!(
                "{} holds campaign {:?} ({} tasks, fingerprint {}), not this one ({} tasks, {}): plan into another --dir",
                dir.display(),
                meta.name,
                meta.tasks,
                short(&meta.fingerprint),
                tasks.len(),
                short(&fingerprint)
            ),
        ));
    }
    if let Ok(mut rd) = std::fs::read_dir(dir) {
        if rd.next().is_some() {
            return Err(CampaignError::store(
                dir,
                "exists and is not empty, but holds no campaign: plan into a new or empty directory",
            ));
        }
    }
    std::fs::create_dir_all(dir).map_err(|e| CampaignError::io(dir, e))?;
    store.create_dirs()?;
    let meta = Meta {
        format: FORMAT,
        name: campaign.file.name.clone(),
        protocol: campaign.file.protocol,
        fingerprint: fingerprint.clone(),
        tasks: tasks.len(),
        realizations: campaign.file.realizations,
        seed: campaign.file.seed,
        base_params: campaign.base_params(),
        axes: campaign.axes.clone(),
        resources: campaign.file.resources.clone(),
        source: std::fs::canonicalize(&campaign.path).unwrap_or_else(|_| campaign.path.clone()),
    };
    write_atomic(&store.tasks_path(), &bytes)?;
    if let Ok(text) = std::fs::read(&campaign.path) {
        write_atomic(&dir.join("campaign.toml"), &text)?;
    }
    let m = serde_json::to_vec_pretty(&meta)
        .map_err(|e| CampaignError::Other(format!("encoding campaign.json: {e}")))?;
    // campaign.json last: its presence means the table is complete.
    write_atomic(&store.meta_path(), &m)?;
    Ok(Planned::New {
        tasks: tasks.len(),
        fingerprint,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table_of(text: &str) -> toml::Table {
        toml::from_str(text).unwrap()
    }

    #[test]
    fn overrides_reach_into_tables_and_check_types() {
        let mut t = table_of("n = 5\nlz = 1.8\n[grain]\nalpha_t = 0.87\n");
        apply_override(&mut t, "grain.alpha_t", &toml::Value::Integer(0)).unwrap();
        assert_eq!(t["grain"]["alpha_t"], toml::Value::Float(0.0));
        let e = apply_override(&mut t, "grain.alpah_t", &toml::Value::Float(0.1)).unwrap_err();
        assert!(
            e.contains("no key `alpah_t`") && e.contains("alpha_t"),
            "{e}"
        );
        let e = apply_override(&mut t, "colour", &toml::Value::Float(0.1)).unwrap_err();
        assert!(e.contains("the params have no key `colour`"), "{e}");
        let e = apply_override(&mut t, "n", &toml::Value::Float(0.5)).unwrap_err();
        assert!(e.contains("integer"), "{e}");
        let e = apply_override(&mut t, "n.x", &toml::Value::Float(0.5)).unwrap_err();
        assert!(e.contains("not a table"), "{e}");
    }
}
