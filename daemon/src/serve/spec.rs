//! A queued run's protocol: a small TOML file (or the same text inline) naming the run, its
//! length and its schedule, applied to the service's config for that run only.
//!
//! ```toml
//! name = "quench-2.4"        # optional: the files' prefix (default run-<id>)
//! duration_s = 0             # optional: 0 = until the protocol ends (default)
//! [[step]]                   # the [protocol] steps of a config (hold, ramp, settle_then_jump)
//! kind = "settle_then_jump"
//! settle_s = 300
//! gamma = 2.4
//! duration_s = 3000
//! [[video]]                  # optional camera videos (start_s, duration_s)
//! start_s = 600
//! duration_s = 300
//! ```

use serde::{Deserialize, Serialize};

use crate::config::{Config, ProtocolConfig, Step, VideoWindow};

/// A run's protocol as queued.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RunSpec {
    /// The run's name: the prefix of its files.
    #[serde(default)]
    pub name: Option<String>,
    /// Device-time length, in s; 0 (the default) = until the protocol ends, or with no
    /// steps until an operator stops it.
    #[serde(default)]
    pub duration_s: f64,
    /// The setpoint programme, in order (empty: hold `control.setpoint`).
    #[serde(default)]
    pub step: Vec<Step>,
    /// Camera videos.
    #[serde(default)]
    pub video: Vec<VideoWindow>,
}

/// Why a protocol was refused: where (`source`, line) and what (key, reason).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}{}: {message}", line.map(|l| format!(":{l}")).unwrap_or_default())]
pub struct SpecError {
    /// The file (or `<inline>`).
    pub file: String,
    /// 1-based line of the offending key, when known.
    pub line: Option<usize>,
    /// The key and the reason.
    pub message: String,
}

impl RunSpec {
    /// Parse `text` (named `source` in errors) and check it against `cfg`, as the run would
    /// start with it: a syntax error, an unknown key or a value out of the config's bounds
    /// is refused with its line and key.
    pub fn parse(text: &str, source: &str, cfg: &Config) -> Result<RunSpec, SpecError> {
        let spec: RunSpec = toml::from_str(text).map_err(|e| SpecError {
            file: source.to_string(),
            line: e
                .span()
                .map(|span| parse_error_line(text, span, e.message())),
            message: e.message().trim_end().to_string(),
        })?;
        spec.check(cfg).map_err(|(key, reason)| SpecError {
            file: source.to_string(),
            line: line_of(text, &key),
            message: format!("key `{key}`: {reason}"),
        })?;
        Ok(spec)
    }

    /// Check against `cfg`: `Err((key, reason))` with the key as written in the protocol
    /// (`step[1].gamma`).
    pub fn check(&self, cfg: &Config) -> Result<(), (String, String)> {
        if let Some(name) = &self.name {
            crate::runtime::check_run_name(name).map_err(|e| ("name".to_string(), e))?;
        }
        self.apply(cfg).validate().map_err(|(key, reason)| {
            let key = match key.as_str() {
                "run.duration_s" => "duration_s".to_string(),
                k => k.strip_prefix("protocol.").unwrap_or(k).to_string(),
            };
            (key, reason)
        })
    }

    /// `cfg` with this run's length and schedule.
    pub fn apply(&self, cfg: &Config) -> Config {
        let mut c = cfg.clone();
        c.run.duration_s = self.duration_s;
        c.protocol = ProtocolConfig {
            step: self.step.clone(),
            video: self.video.clone(),
        };
        c
    }

    /// The longest the run can take on the device clock, in s: its duration, or the soft
    /// start's timeout, the steps and the soft stop from the drive limit; `None` for a run
    /// that holds until it is stopped.
    pub fn longest_s(&self, cfg: &Config) -> Option<f64> {
        let steps: f64 = self
            .step
            .iter()
            .map(|s| match *s {
                Step::Hold { duration_s, .. } | Step::Ramp { duration_s, .. } => duration_s,
                Step::SettleThenJump {
                    settle_s,
                    duration_s,
                    ..
                } => settle_s + duration_s,
            })
            .sum();
        let sv = &cfg.supervisor;
        let bounded = if self.duration_s > 0.0 {
            Some(self.duration_s)
        } else if !self.step.is_empty() {
            Some(sv.soft_start_timeout_s + steps)
        } else {
            None
        };
        bounded.map(|t| t + cfg.limits.amplitude_max_v / sv.soft_stop_rate_v_per_s)
    }
}

/// The 1-based line of a parse error at `span`: where the unknown key it names is written
/// inside the span (toml gives a tagged table's whole span for it), else the span's start.
fn parse_error_line(text: &str, span: std::ops::Range<usize>, message: &str) -> usize {
    let line_at = |at: usize| text[..at.min(text.len())].matches('\n').count() + 1;
    let unknown = message
        .strip_prefix("unknown field `")
        .and_then(|m| m.split_once('`'))
        .map(|(k, _)| k);
    let start = span.start.min(text.len());
    let inside = &text[start..span.end.clamp(start, text.len())];
    unknown
        .and_then(|k| {
            let mut at = start;
            inside.split_inclusive('\n').find_map(|l| {
                let here = at;
                at += l.len();
                let rest = l.trim_start().strip_prefix(k)?;
                rest.trim_start().starts_with('=').then_some(here)
            })
        })
        .map_or_else(|| line_at(start), line_at)
}

/// The 1-based line where `key` (`duration_s`, `step[1].gamma`, `video[0]`) is written in
/// `text`, if the text parses.
fn line_of(text: &str, key: &str) -> Option<usize> {
    let doc: toml_edit::ImDocument<&str> = toml_edit::ImDocument::parse(text).ok()?;
    let (head, field) = match key.split_once('.') {
        Some((h, f)) => (h, Some(f)),
        None => (key, None),
    };
    let span = match head.split_once('[') {
        Some((array, index)) => {
            let i: usize = index.strip_suffix(']')?.parse().ok()?;
            let table = doc.get(array)?.as_array_of_tables()?.get(i)?;
            match field.and_then(|f| table.get(f)) {
                Some(item) => item.span().or_else(|| table.span()),
                None => table.span(),
            }
        }
        None => doc.get(head)?.span(),
    }?;
    Some(text[..span.start.min(text.len())].matches('\n').count() + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    const QUENCH: &str = "name = \"quench\"\n\
        [[step]]\nkind = \"settle_then_jump\"\nsettle_s = 10\ngamma = 2.4\nduration_s = 20\n\
        [[step]]\nkind = \"ramp\"\ngamma = 2.6\nduration_s = 5\n\
        [[video]]\nstart_s = 1\nduration_s = 3\n";

    fn cfg() -> Config {
        Config::embedded().unwrap()
    }

    #[test]
    fn a_protocol_is_applied_to_the_config_for_its_run() {
        let c = cfg();
        let spec = RunSpec::parse(QUENCH, "q.toml", &c).unwrap();
        assert_eq!(spec.name.as_deref(), Some("quench"));
        let run = spec.apply(&c);
        assert_eq!(run.protocol.step.len(), 2);
        assert_eq!(run.protocol.video.len(), 1);
        assert_eq!(run.run.duration_s, 0.0);
        let sv = &c.supervisor;
        let expect =
            sv.soft_start_timeout_s + 35.0 + c.limits.amplitude_max_v / sv.soft_stop_rate_v_per_s;
        assert_eq!(spec.longest_s(&c), Some(expect));
        assert_eq!(RunSpec::default().longest_s(&c), None);
    }

    #[test]
    fn the_example_protocols_fit_the_default_and_the_rig_configs() {
        let rig = Config::parse(include_str!("../../../configs/rig.toml"), "rig.toml").unwrap();
        for (file, text) in [
            (
                "gamma-ramp",
                include_str!("../../../configs/protocols/gamma-ramp.toml"),
            ),
            (
                "quench",
                include_str!("../../../configs/protocols/quench.toml"),
            ),
            (
                "pid",
                include_str!("../../../configs/protocols/pid-3000s-videos.toml"),
            ),
        ] {
            for c in [cfg(), rig.clone()] {
                let spec = RunSpec::parse(text, file, &c).unwrap_or_else(|e| panic!("{e}"));
                assert!(spec.longest_s(&c).unwrap() >= 3000.0, "{file}");
            }
        }
    }

    #[test]
    fn a_bad_protocol_is_refused_with_its_line_and_key() {
        let c = cfg();
        let e =
            RunSpec::parse(&QUENCH.replace("gamma = 2.6", "gamma = 9"), "q.toml", &c).unwrap_err();
        assert_eq!(e.line, Some(9), "{e}");
        assert!(
            e.to_string().starts_with("q.toml:9: key `step[1].gamma`"),
            "{e}"
        );
        let e = RunSpec::parse(&QUENCH.replace("settle_s", "setle_s"), "q.toml", &c).unwrap_err();
        assert_eq!(e.line, Some(4), "{e}");
        assert!(e.message.contains("setle_s"), "{e}");
        let e = RunSpec::parse("duration_s = -1\n", "<inline>", &c).unwrap_err();
        assert_eq!(e.to_string().split(": ").next(), Some("<inline>:1"), "{e}");
        assert!(e.message.contains("`duration_s`"), "{e}");
        let e = RunSpec::parse("[[video]]\nstart_s = 0\nduration_s = 1e4\n", "v", &c).unwrap_err();
        assert_eq!(e.line, Some(3), "{e}");
        let e = RunSpec::parse("name = \"a/b\"\n", "n", &c).unwrap_err();
        assert_eq!(e.line, Some(1), "{e}");
        // A name goes into file names and systemd's STATUS= line: no line breaks.
        let e = RunSpec::parse("name = \"x\\nWATCHDOG_USEC=1\"\n", "n", &c).unwrap_err();
        assert!(e.message.contains("not allowed"), "{e}");
        let e = RunSpec::parse("[[step]\n", "s", &c).unwrap_err();
        assert_eq!(e.line, Some(1), "{e}");
    }
}
