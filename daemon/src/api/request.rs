//! What a client may ask: the status, or one of the control thread's [`Command`]s.

use serde::{Deserialize, Serialize};

use crate::control::Command;

/// One request line: `{"cmd":"status"}`, or a [`Command`] in its JSON form
/// (`{"cmd":"set_setpoint","gamma":2.3}`). `shakerd ctl` takes the same as subcommands.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, clap::Subcommand)]
#[serde(tag = "cmd", rename_all = "snake_case", deny_unknown_fields)]
pub enum Request {
    /// Print the controller's status.
    Status {},
    /// A command for the control thread.
    #[serde(untagged)]
    #[command(flatten)]
    Command(Command),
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
        assert!(serde_json::from_str::<Request>(r#"{"cmd":"status","x":1}"#).is_err());
        let e = serde_json::from_str::<Request>(r#"{"cmd":"launch"}"#).unwrap_err();
        assert!(!e.to_string().is_empty());
    }
}
