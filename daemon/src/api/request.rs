//! What a client may ask: the status, or one of the control thread's [`Command`]s.

use serde::de::Error as _;
use serde::{Deserialize, Deserializer, Serialize};

use crate::control::Command;

/// One request line: `{"cmd":"status"}`, or a [`Command`] in its JSON form
/// (`{"cmd":"set_setpoint","gamma":2.3}`). `shakerd ctl` takes the same as subcommands.
#[derive(Debug, Clone, PartialEq, Serialize, clap::Subcommand)]
#[serde(tag = "cmd", rename_all = "snake_case")]
pub enum Request {
    /// Print the controller's status.
    Status {},
    /// A command for the control thread.
    #[serde(untagged)]
    #[command(flatten)]
    Command(Command),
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
        Command::deserialize(v).map(Request::Command).map_err(|e| {
            // The commands' list of `cmd`s, with the one request that is not a command.
            D::Error::custom(e.to_string().replacen(
                "expected one of `",
                "expected one of `status`, `",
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
            e.contains("unknown variant `launch`") && e.contains("`status`, `set_setpoint`"),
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
        let e = err("{}");
        assert!(e.contains("missing field `cmd`"), "{e}");
    }
}
