//! A run's files: the rotation parts of `{name}_{NNN}.mcap` names, and [`resolve_files`],
//! which turns the command line into the run's files in rotation order.

use std::path::{Path, PathBuf};

use crate::log::{io_err, LogError};

/// Split `{name}_{NNN}.mcap` into `(name, NNN)`.
fn rotation_parts(path: &Path) -> Option<(String, u32)> {
    let stem = path.file_name()?.to_str()?.strip_suffix(".mcap")?;
    let (name, idx) = stem.rsplit_once('_')?;
    if idx.len() >= 3 && idx.bytes().all(|b| b.is_ascii_digit()) {
        Some((name.to_string(), idx.parse().ok()?))
    } else {
        None
    }
}

fn mcap_files_in(dir: &Path) -> Result<Vec<PathBuf>, LogError> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(io_err(dir))? {
        let p = e.map_err(io_err(dir))?.path();
        if p.extension().is_some_and(|x| x == "mcap") && p.is_file() {
            out.push(p);
        }
    }
    Ok(out)
}

/// The files of one run, in rotation order, from what the user named: several files (taken as
/// given, sorted by name), a directory holding one run's `{name}_{NNN}.mcap` files, or one
/// file of a rotated run (all its siblings). A single file that is not named like a rotated
/// file (or a `.recovered.mcap`) is taken alone.
///
/// # Errors
/// [`LogError::NoFiles`] for an empty directory or one with several runs; [`LogError::Io`].
pub fn resolve_files(args: &[PathBuf]) -> Result<Vec<PathBuf>, LogError> {
    let sort = |v: &mut Vec<PathBuf>| {
        v.sort_by_key(|p| {
            rotation_parts(p).map_or_else(|| (p.display().to_string(), 0), |(n, i)| (n, i))
        })
    };
    match args {
        [] => Err(LogError::NoFiles {
            path: String::new(),
            reason: "no file given".into(),
        }),
        [one] if one.is_dir() => {
            let files = mcap_files_in(one)?;
            let mut runs: Vec<String> = files
                .iter()
                .filter_map(|p| rotation_parts(p).map(|r| r.0))
                .collect();
            runs.sort();
            runs.dedup();
            let mut files: Vec<PathBuf> = match runs.as_slice() {
                [run] => files
                    .into_iter()
                    .filter(|p| rotation_parts(p).is_some_and(|r| &r.0 == run))
                    .collect(),
                [] if files.len() == 1 => files,
                [] => {
                    return Err(LogError::NoFiles {
                        path: one.display().to_string(),
                        reason: format!(
                            "{} .mcap files, none named like a run (NAME_NNN.mcap); name them",
                            files.len()
                        ),
                    })
                }
                _ => {
                    return Err(LogError::NoFiles {
                        path: one.display().to_string(),
                        reason: format!(
                            "the directory holds several runs ({}); name a file of one",
                            runs.join(", ")
                        ),
                    })
                }
            };
            if files.is_empty() {
                return Err(LogError::NoFiles {
                    path: one.display().to_string(),
                    reason: "no .mcap files in the directory".into(),
                });
            }
            sort(&mut files);
            Ok(files)
        }
        [one] => {
            let Some((name, _)) = rotation_parts(one) else {
                return Ok(vec![one.clone()]);
            };
            let dir = match one.parent() {
                Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
                _ => PathBuf::from("."),
            };
            if !one.exists() {
                return Err(LogError::Io {
                    path: one.display().to_string(),
                    source: std::io::Error::from(std::io::ErrorKind::NotFound),
                });
            }
            let mut files: Vec<PathBuf> = mcap_files_in(&dir)?
                .into_iter()
                .filter(|p| rotation_parts(p).is_some_and(|r| r.0 == name))
                .collect();
            if files.is_empty() {
                files.push(one.clone());
            }
            sort(&mut files);
            Ok(files)
        }
        many => {
            let mut files = many.to_vec();
            sort(&mut files);
            files.dedup();
            Ok(files)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touch(dir: &Path, names: &[&str]) {
        for n in names {
            std::fs::write(dir.join(n), b"").unwrap();
        }
    }

    #[test]
    fn rotated_files_are_found_and_ordered() {
        let dir = std::env::temp_dir().join(format!("shakerd-resolve-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        touch(
            &dir,
            &[
                "run_a_002.mcap",
                "run_a_000.mcap",
                "run_a_001.mcap",
                "notes.txt",
            ],
        );
        let want: Vec<PathBuf> = ["run_a_000.mcap", "run_a_001.mcap", "run_a_002.mcap"]
            .iter()
            .map(|n| dir.join(n))
            .collect();
        assert_eq!(resolve_files(std::slice::from_ref(&dir)).unwrap(), want);
        assert_eq!(resolve_files(&[dir.join("run_a_000.mcap")]).unwrap(), want);
        assert_eq!(
            resolve_files(&[want[2].clone(), want[0].clone(), want[1].clone()]).unwrap(),
            want
        );
        // A recovered file is taken alone; two runs in a directory are ambiguous.
        touch(&dir, &["run_b_000.mcap", "run_a_000.recovered.mcap"]);
        let r = dir.join("run_a_000.recovered.mcap");
        assert_eq!(resolve_files(std::slice::from_ref(&r)).unwrap(), vec![r]);
        let e = resolve_files(std::slice::from_ref(&dir))
            .unwrap_err()
            .to_string();
        assert!(e.contains("several runs") && e.contains("run_b"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
