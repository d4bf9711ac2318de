//! `[protocol]`: the run's schedule of setpoints ([`Step`]) and camera videos
//! ([`VideoWindow`]).

use serde::{Deserialize, Serialize};

/// `[protocol]`: the run's schedule. Times count from the end of the soft start (the
/// moment Γ first reaches the first setpoint), on the device clock.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProtocolConfig {
    /// `[[protocol.step]]`, executed in order; empty = hold `control.setpoint`. After the
    /// last step the run soft-stops.
    pub step: Vec<Step>,
    /// `[[protocol.video]]`: camera videos.
    pub video: Vec<VideoWindow>,
}

/// One step of a protocol.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "snake_case")]
pub enum Step {
    /// Hold Γ at `gamma` for `duration_s` seconds.
    Hold {
        /// Setpoint (dimensionless).
        gamma: f64,
        /// Duration, in s.
        duration_s: f64,
    },
    /// Ramp the setpoint linearly from its current value to `gamma` over `duration_s`.
    Ramp {
        /// Final setpoint (dimensionless).
        gamma: f64,
        /// Duration, in s.
        duration_s: f64,
    },
    /// The paper's quench: hold `settle_gamma` (Γ_f, default 2) for `settle_s`, then jump
    /// to `gamma` and hold it for `duration_s`.
    SettleThenJump {
        /// Settling setpoint Γ_f. Default 2.
        #[serde(default = "default_settle_gamma")]
        settle_gamma: f64,
        /// Settling time, in s.
        settle_s: f64,
        /// Setpoint after the jump.
        gamma: f64,
        /// Time held after the jump, in s.
        duration_s: f64,
    },
}

fn default_settle_gamma() -> f64 {
    2.0
}

/// A camera video: start at `start_s` (protocol time), last `duration_s`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct VideoWindow {
    /// Start, in s of protocol time.
    pub start_s: f64,
    /// Length, in s; at most `camera.max_video_s`.
    pub duration_s: f64,
}

#[cfg(test)]
mod tests {
    use crate::config::{Config, Step};

    #[test]
    fn protocol_steps_parse_and_are_checked() {
        let text = r#"
[[protocol.step]]
kind = "settle_then_jump"
settle_s = 10
gamma = 2.4
duration_s = 100

[[protocol.step]]
kind = "ramp"
gamma = 2.6
duration_s = 20

[[protocol.video]]
start_s = 5
duration_s = 60
"#;
        let c = Config::parse(text, "p.toml").unwrap();
        assert_eq!(
            c.protocol.step[0],
            Step::SettleThenJump {
                settle_gamma: 2.0,
                settle_s: 10.0,
                gamma: 2.4,
                duration_s: 100.0
            }
        );
        let bad = text.replace("gamma = 2.6", "gamma = 9");
        let e = Config::parse(&bad, "p.toml").unwrap_err();
        assert!(e.to_string().contains("protocol.step[1].gamma"), "{e}");
        let long = text.replace("duration_s = 60", "duration_s = 400");
        let e = Config::parse(&long, "p.toml").unwrap_err();
        assert!(e.to_string().contains("camera's memory"), "{e}");
    }
}
