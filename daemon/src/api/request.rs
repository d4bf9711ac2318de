//! What a client may ask: the status, one of the control thread's [`Command`]s, or (of
//! `shakerd serve`) the run queue's [`ServiceRequest`]s.

use std::path::PathBuf;

use serde::de::Error as _;
use serde::{Deserialize, Deserializer, Serialize};

use crate::control::Command;

/// One request line: `{"cmd":"status"}`, or a [`Command`] in its JSON form
/// (`{"cmd":"set_setpoint","gamma":2.3}`). `shakerd ctl` takes the same as subcommands.
#[derive(Debug, Clone, PartialEq, Serialize, clap::Subcommand)]
#[serde(tag = "cmd", rename_all = "snake_case")]
pub enum Request {
    /// Print the controller's status (of `shakerd serve`: the service's, with the run's).
    Status {},
    /// A request to `shakerd serve`'s run queue.
    #[serde(untagged)]
    #[command(flatten)]
    Service(ServiceRequest),
    /// A command for the control thread.
    #[serde(untagged)]
    #[command(flatten)]
    Command(Command),
}

/// `shakerd serve`'s run queue. A run is one protocol (a TOML file: name, duration, steps,
/// videos; see `configs/protocols/`) on the service's config, with its own log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Subcommand)]
#[serde(tag = "cmd", rename_all = "snake_case", deny_unknown_fields)]
pub enum ServiceRequest {
    /// Queue a run; it starts when the runs before it are done.
    Queue(RunRequest),
    /// Start a run now: refused while a run is in progress or queued.
    Run(RunRequest),
    /// The run in progress, the queue and the finished runs.
    List {},
    /// Cancel run ID: a queued run leaves the queue, the running one soft-stops (drive
    /// ramped down and off, its log closed).
    Cancel {
        /// The run's id (from `queue` or `list`).
        id: u64,
    },
}

/// `{"cmd":"queue","protocol":"<TOML text>","source":"ramp.toml","name":"r1"}`; on the
/// command line `shakerd ctl queue FILE` reads the file and sends its text.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(deny_unknown_fields)]
pub struct RunRequest {
    /// The protocol file (TOML; `-`: standard input).
    #[arg(value_name = "FILE", required_unless_present = "protocol")]
    #[serde(skip)]
    pub file: Option<PathBuf>,
    /// The protocol's TOML text itself, instead of a file.
    #[arg(long, value_name = "TOML", conflicts_with = "file")]
    #[serde(default)]
    pub protocol: Option<String>,
    /// Where the text came from, named in errors (`shakerd ctl` sends the file's name).
    #[arg(skip)]
    #[serde(default)]
    pub source: Option<String>,
    /// The run's name, the prefix of its files (default: the protocol's `name`, else
    /// `run-<id>`).
    #[arg(long)]
    #[serde(default)]
    pub name: Option<String>,
}

impl RunRequest {
    /// Read the file (if named) into `protocol`, as `shakerd ctl` sends it: the daemon may
    /// not be allowed to read the operator's files.
    pub fn load_file(&mut self) -> anyhow::Result<()> {
        use anyhow::Context as _;
        let Some(file) = self.file.take() else {
            return Ok(());
        };
        let text = if file.as_os_str() == "-" {
            std::io::read_to_string(std::io::stdin()).context("reading the protocol from stdin")?
        } else {
            std::fs::read_to_string(&file)
                .with_context(|| format!("reading the protocol {}", file.display()))?
        };
        self.protocol = Some(text);
        self.source = Some(if file.as_os_str() == "-" {
            "<stdin>".into()
        } else {
            file.display().to_string()
        });
        Ok(())
    }
}

/// Read by hand so that a bad request hears what is wrong with it (the command's own error:
/// an unknown `cmd`, a missing or unknown field, a wrong type), not serde's "no variant
/// matched".
impl<'de> Deserialize<'de> for Request {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Request, D::Error> {
        let v = serde_json::Value::deserialize(d)?;
        if v.get("cmd").and_then(serde_json::Value::as_str) == Some("status") {
            #[derive(Deserialize)]
            #[serde(deny_unknown_fields)]
            struct Status {
                #[serde(rename = "cmd")]
                _cmd: String,
            }
            return Status::deserialize(v)
                .map(|_| Request::Status {})
                .map_err(D::Error::custom);
        }
        if let Some("queue" | "run" | "list" | "cancel") =
            v.get("cmd").and_then(serde_json::Value::as_str)
        {
            return ServiceRequest::deserialize(v)
                .map(Request::Service)
                .map_err(D::Error::custom);
        }
        Command::deserialize(v).map(Request::Command).map_err(|e| {
            // The commands' list of `cmd`s, with the requests that are not commands.
            D::Error::custom(e.to_string().replacen(
                "expected one of `",
                "expected one of `status`, `queue`, `run`, `list`, `cancel`, `",
                1,
            ))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_parse_from_json_lines() {
        let r: Request =
            serde_json::from_str(r#"{"cmd":"ramp","gamma":2.4,"duration_s":5}"#).unwrap();
        assert_eq!(
            r,
            Request::Command(Command::Ramp {
                gamma: 2.4,
                duration_s: 5.0
            })
        );
        let s: Request = serde_json::from_str(r#"{"cmd":"status"}"#).unwrap();
        assert_eq!(s, Request::Status {});
        assert_eq!(
            serde_json::to_string(&Request::Command(Command::Abort {})).unwrap(),
            r#"{"cmd":"abort"}"#
        );
        assert_eq!(
            serde_json::to_string(&Request::Status {}).unwrap(),
            r#"{"cmd":"status"}"#
        );
        // A bad request hears what is wrong with it.
        let err = |line: &str| {
            serde_json::from_str::<Request>(line)
                .unwrap_err()
                .to_string()
        };
        let e = err(r#"{"cmd":"status","x":1}"#);
        assert!(e.contains("unknown field `x`"), "{e}");
        let e = err(r#"{"cmd":"launch"}"#);
        assert!(
            e.contains("unknown variant `launch`") && e.contains("`cancel`, `set_setpoint`"),
            "{e}"
        );
        let e = err(r#"{"cmd":"ramp","gamma":2.4}"#);
        assert!(e.contains("missing field `duration_s`"), "{e}");
        let e = err(r#"{"cmd":"set_setpoint","gamma":"2"}"#);
        assert!(
            e.contains("invalid type: string \"2\", expected f64"),
            "{e}"
        );
        let e = err(r#"{"cmd":"stop","x":1}"#);
        assert!(e.contains("unknown field `x`"), "{e}");
        let q: Request =
            serde_json::from_str(r#"{"cmd":"queue","protocol":"duration_s = 5","name":"a"}"#)
                .unwrap();
        assert_eq!(
            q,
            Request::Service(ServiceRequest::Queue(RunRequest {
                file: None,
                protocol: Some("duration_s = 5".into()),
                source: None,
                name: Some("a".into()),
            }))
        );
        assert_eq!(
            serde_json::to_string(&q).unwrap(),
            r#"{"cmd":"queue","protocol":"duration_s = 5","source":null,"name":"a"}"#
        );
        let c: Request = serde_json::from_str(r#"{"cmd":"cancel","id":3}"#).unwrap();
        assert_eq!(c, Request::Service(ServiceRequest::Cancel { id: 3 }));
        let e = err(r#"{"cmd":"cancel"}"#);
        assert!(e.contains("missing field `id`"), "{e}");
        let e = err(r#"{"cmd":"queue","protocl":"x"}"#);
        assert!(e.contains("unknown field `protocl`"), "{e}");
        let e = err("{}");
        assert!(e.contains("missing field `cmd`"), "{e}");
    }
}
