//! The operator's commands to the control thread, the queue they travel on, and the
//! control thread's replies: the one vocabulary every interface that commands the rig uses
//! (the socket API's JSON lines and `shakerd ctl` are this enum, serialised and parsed).

use crossbeam_channel::{bounded, Receiver, Sender};
use serde::{Deserialize, Serialize};

use crate::config::Config;

/// What became of an operator command once the control thread handled it: the event it
/// logged (`ok` false for a refusal).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CommandReply {
    /// Applied (`false`: refused, or the device refused it).
    pub ok: bool,
    /// The event kind logged for it (`none` when it changed nothing).
    pub event: &'static str,
    /// The event's message.
    pub message: String,
}

/// An operator command. On the socket it is a JSON object whose `cmd` names the variant
/// (`{"cmd":"ramp","gamma":2.5,"duration_s":10}`); on the command line, `shakerd ctl` takes
/// it as a subcommand. The control thread checks it against the config's bounds (setpoint
/// range, the camera's memory) and refuses with a `command_refused` event what is outside.
#[derive(
    Debug, Clone, Copy, PartialEq, Deserialize, Serialize, clap::Subcommand, schemars::JsonSchema,
)]
#[serde(tag = "cmd", rename_all = "snake_case", deny_unknown_fields)]
pub enum Command {
    /// Step the setpoint to GAMMA and hold it (ramped at `control.setpoint_rate_per_s`;
    /// suspends the protocol).
    #[command(name = "setpoint")]
    SetSetpoint {
        /// New setpoint Γ.
        #[arg(allow_negative_numbers = true)]
        gamma: f64,
    },
    /// Ramp the setpoint linearly to GAMMA over DURATION_S seconds of device time (at most
    /// at the setpoint rate), then hold it.
    Ramp {
        /// Final setpoint Γ.
        #[arg(allow_negative_numbers = true)]
        gamma: f64,
        /// Ramp duration, in s.
        #[arg(allow_negative_numbers = true)]
        duration_s: f64,
    },
    /// Start a video of DURATION_S seconds.
    VideoStart {
        /// Length, in s.
        #[arg(allow_negative_numbers = true)]
        duration_s: f64,
    },
    /// Stop the video in progress.
    VideoStop {},
    /// Hold the drive at VOLTS (V peak; PID in manual); limits and the supervisor still
    /// apply.
    #[serde(rename = "manual")]
    #[command(name = "manual")]
    ManualDrive {
        /// Drive amplitude, in V peak.
        #[arg(allow_negative_numbers = true)]
        volts: f64,
    },
    /// Back to closed loop after `manual` (bumpless).
    #[command(name = "auto", alias = "automatic")]
    Automatic {},
    /// Hand the setpoint back to the config's protocol after an operator setpoint or ramp
    /// suspended it: a ramp at `control.setpoint_rate_per_s` to where the protocol was
    /// suspended, then the protocol goes on from there (its videos with it).
    Resume {},
    /// Soft stop.
    Stop {},
    /// Drive safe at once.
    Abort {},
}

impl Command {
    /// The one check of a command against the config's bounds, whichever interface sent
    /// it: the setpoint within `[control.setpoint_min, control.setpoint_max]`, durations
    /// finite and ≥ 0, a video within the camera's memory (`camera.max_video_s`), a manual
    /// drive finite and within `[0, limits.amplitude_max_v]`. `Err` says what is wrong.
    pub fn check(&self, cfg: &Config) -> Result<(), String> {
        let c = &cfg.control;
        let setpoint = |g: f64| {
            if g.is_finite() && g >= c.setpoint_min && g <= c.setpoint_max {
                Ok(())
            } else {
                Err(format!(
                    "setpoint {g} outside the configured bounds [{}, {}] \
                     (control.setpoint_min, control.setpoint_max)",
                    c.setpoint_min, c.setpoint_max
                ))
            }
        };
        match *self {
            Command::SetSetpoint { gamma } => setpoint(gamma),
            Command::Ramp { gamma, duration_s } => {
                setpoint(gamma)?;
                if duration_s.is_finite() && duration_s >= 0.0 {
                    Ok(())
                } else {
                    Err(format!(
                        "ramp duration {duration_s} s must be a finite number >= 0"
                    ))
                }
            }
            Command::VideoStart { duration_s } => {
                let max = cfg.camera.max_video_s;
                if duration_s.is_finite() && duration_s > 0.0 && duration_s <= max {
                    Ok(())
                } else {
                    Err(format!(
                        "video of {duration_s} s: must be > 0 and at most the camera's \
                         memory, {max} s (camera.max_video_s)"
                    ))
                }
            }
            Command::ManualDrive { volts } => {
                let max = cfg.limits.amplitude_max_v;
                if volts.is_finite() && (0.0..=max).contains(&volts) {
                    Ok(())
                } else {
                    Err(format!(
                        "manual drive {volts} V must be within [0, {max}] V \
                         (limits.amplitude_max_v)"
                    ))
                }
            }
            Command::VideoStop {}
            | Command::Automatic {}
            | Command::Resume {}
            | Command::Stop {}
            | Command::Abort {} => Ok(()),
        }
    }
}

/// A command and where its reply goes.
pub struct Queued {
    /// The command.
    pub cmd: Command,
    /// Where the control thread's reply goes (`None`: nobody waits for it).
    pub reply: Option<tokio::sync::oneshot::Sender<CommandReply>>,
}

/// Commands waiting for the control thread.
const QUEUE_LEN: usize = 64;

impl Command {
    /// Every command's `cmd` name with the JSON schema of its fields (the object without
    /// `cmd`), derived from this enum: the live view's Foxglove services are these.
    pub fn field_schemas() -> Vec<(String, serde_json::Value)> {
        let root = serde_json::to_value(schemars::schema_for!(Command)).unwrap_or_default();
        let defs = root.get("$defs").cloned();
        let variants = root
            .get("oneOf")
            .and_then(serde_json::Value::as_array)
            .cloned()
            .unwrap_or_default();
        variants
            .into_iter()
            .filter_map(|mut v| {
                let obj = v.as_object_mut()?;
                let props = obj.get_mut("properties")?.as_object_mut()?;
                let name = props.remove("cmd")?.get("const")?.as_str()?.to_string();
                if let Some(req) = obj.get_mut("required").and_then(|r| r.as_array_mut()) {
                    req.retain(|k| k != "cmd");
                }
                obj.insert(
                    "$schema".into(),
                    "https://json-schema.org/draft/2020-12/schema".into(),
                );
                obj.insert("title".into(), format!("shakerd.{name}").into());
                if let Some(d) = &defs {
                    obj.insert("$defs".into(), d.clone());
                }
                Some((name, v))
            })
            .collect()
    }
}

/// The control thread's command inbox, and the interfaces' end of it: every interface that
/// commands the rig goes through here, and hears back what the control thread did. A
/// command wakes a control thread waiting for samples.
pub struct CommandQueue {
    tx: Sender<Queued>,
}

impl CommandQueue {
    /// A queue and the control thread's end of it.
    pub fn new() -> (CommandQueue, Receiver<Queued>) {
        let (tx, rx) = bounded(QUEUE_LEN);
        (CommandQueue { tx }, rx)
    }

    /// Queue a command for the control thread; its reply arrives on the receiver once the
    /// control thread has applied or refused it (dropped unanswered if the run ends first).
    /// `Err` says why it could not be queued.
    pub fn send(
        &self,
        cmd: Command,
    ) -> Result<tokio::sync::oneshot::Receiver<CommandReply>, &'static str> {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let q = Queued {
            cmd,
            reply: Some(tx),
        };
        match self.tx.try_send(q) {
            Ok(()) => Ok(rx),
            Err(crossbeam_channel::TrySendError::Full(_)) => Err("command queue full"),
            Err(crossbeam_channel::TrySendError::Disconnected(_)) => {
                Err("the run has ended: no control thread takes commands")
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> Config {
        Config::embedded().unwrap()
    }

    /// The live view's services are the commands: every `cmd` with its fields, and a
    /// request built from a schema's fields parses as that command.
    #[test]
    fn every_command_has_a_field_schema() {
        let schemas = Command::field_schemas();
        let names: Vec<&str> = schemas.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(
            names,
            [
                "set_setpoint",
                "ramp",
                "video_start",
                "video_stop",
                "manual",
                "automatic",
                "resume",
                "stop",
                "abort"
            ]
        );
        for (name, schema) in &schemas {
            assert!(
                schema["properties"].get("cmd").is_none(),
                "{name}: {schema}"
            );
            let mut req = serde_json::json!({ "cmd": name });
            for field in schema["required"].as_array().into_iter().flatten() {
                assert_eq!(
                    schema["properties"][field.as_str().unwrap()]["type"],
                    "number"
                );
                req[field.as_str().unwrap()] = 1.0.into();
            }
            let cmd: Command = serde_json::from_value(req.clone())
                .unwrap_or_else(|e| panic!("{name}: {req} does not parse: {e}"));
            assert_eq!(serde_json::to_value(cmd).unwrap()["cmd"], *name);
        }
    }

    #[test]
    fn commands_outside_the_configs_bounds_are_refused() {
        let c = cfg();
        let (lo, hi) = (c.control.setpoint_min, c.control.setpoint_max);
        let max_video = c.camera.max_video_s;
        let max_v = c.limits.amplitude_max_v;
        let ok = [
            Command::SetSetpoint { gamma: lo },
            Command::SetSetpoint { gamma: hi },
            Command::Ramp {
                gamma: hi,
                duration_s: 0.0,
            },
            Command::VideoStart {
                duration_s: max_video,
            },
            Command::ManualDrive { volts: 0.0 },
            Command::ManualDrive { volts: max_v },
            Command::Abort {},
        ];
        for cmd in ok {
            assert_eq!(cmd.check(&c), Ok(()), "{cmd:?}");
        }
        let refused = [
            Command::SetSetpoint { gamma: hi + 0.01 },
            Command::SetSetpoint { gamma: lo - 0.01 },
            Command::SetSetpoint { gamma: f64::NAN },
            Command::Ramp {
                gamma: 2.2,
                duration_s: -1.0,
            },
            Command::Ramp {
                gamma: 2.2,
                duration_s: f64::INFINITY,
            },
            Command::VideoStart {
                duration_s: max_video + 1.0,
            },
            Command::VideoStart { duration_s: 0.0 },
            Command::ManualDrive { volts: -0.1 },
            Command::ManualDrive { volts: max_v + 0.1 },
            Command::ManualDrive { volts: f64::NAN },
        ];
        for cmd in refused {
            let err = cmd.check(&c).expect_err(&format!("{cmd:?} accepted"));
            assert!(err.contains("must") || err.contains("outside"), "{err}");
        }
    }

    #[test]
    fn commands_read_and_write_as_json_lines() {
        let r: Command =
            serde_json::from_str(r#"{"cmd":"ramp","gamma":2.4,"duration_s":5}"#).unwrap();
        assert_eq!(
            r,
            Command::Ramp {
                gamma: 2.4,
                duration_s: 5.0
            }
        );
        let m: Command = serde_json::from_str(r#"{"cmd":"manual","volts":1.5}"#).unwrap();
        assert_eq!(m, Command::ManualDrive { volts: 1.5 });
        assert_eq!(
            serde_json::to_string(&Command::VideoStop {}).unwrap(),
            r#"{"cmd":"video_stop"}"#
        );
        assert!(serde_json::from_str::<Command>(r#"{"cmd":"ramp","gamma":2.4}"#).is_err());
        assert!(
            serde_json::from_str::<Command>(r#"{"cmd":"stop","x":1}"#).is_err(),
            "unknown fields are refused"
        );
    }
}
