//! The run's configuration: one TOML file, read through serde, every key documented with its
//! unit and default, unknown keys rejected.
//!
//! Every table and key is optional: a missing key takes the default written in its doc
//! comment. Errors name the file, the key and the reason ([`ConfigError`]).

mod api;
mod camera;
mod control;
mod devices;
mod limits;
mod live;
mod protocol;
mod realtime;
mod recorder;
mod run;
mod sensor;
mod supervisor;
mod validate;

use std::path::Path;

use serde::{Deserialize, Serialize};

pub use api::ApiConfig;
pub use camera::CameraConfig;
pub use control::ControlConfig;
pub use devices::{
    DaqDevice, DevicesConfig, GeneratorDevice, LoadSetting, LockInDevice, LockInModel,
    LockInReference, LockInTrigger, ReconnectConfig, RigKind, T7Device, T7Endpoints, TriggerDevice,
    LOCKIN_BYTES_PER_READING,
};
pub use limits::LimitsConfig;
pub use live::LiveConfig;
pub use protocol::{ProtocolConfig, Step, VideoWindow};
pub use realtime::RealtimeConfig;
pub use recorder::RecorderConfig;
pub use run::RunConfig;
pub use sensor::SensorConfig;
pub use supervisor::SupervisorConfig;

/// The `[plant]` table. With the simulated plant built in (cargo feature `sim`, on by
/// default) it is the plant's typed, checked configuration; a rig build without it keeps the
/// table as TOML, for `cellsim serve` to read from the same file.
#[cfg(feature = "sim")]
pub type PlantTable = sim_plant::plant::PlantConfig;
/// The `[plant]` table, kept as TOML: this build has no simulated plant (cargo feature
/// `sim`); `cellsim serve` reads the table from the same file.
#[cfg(not(feature = "sim"))]
pub type PlantTable = toml::Table;

/// A whole `shakerd` configuration.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// `[run]`: seed, length and output directory of a run.
    pub run: RunConfig,
    /// `[sensor]`: how the acceleration and phase-reference channels are interpreted.
    pub sensor: SensorConfig,
    /// `[control]`: setpoint, PID gains and cadence.
    pub control: ControlConfig,
    /// `[limits]`: drive limits and the abort limit on Γ.
    pub limits: LimitsConfig,
    /// `[supervisor]`: soft start/stop and the fault detectors.
    pub supervisor: SupervisorConfig,
    /// `[recorder]`: MCAP chunking, compression, flushing and rotation.
    pub recorder: RecorderConfig,
    /// `[camera]`: the trigger pattern of a video.
    pub camera: CameraConfig,
    /// `[protocol]`: the run's schedule of setpoints and videos.
    pub protocol: ProtocolConfig,
    /// `[api]`: the control socket.
    pub api: ApiConfig,
    /// `[live]`: the live view (Foxglove WebSocket server and dashboard).
    pub live: LiveConfig,
    /// `[realtime]`: real-time scheduling of the control thread and locked memory.
    pub realtime: RealtimeConfig,
    /// `[plant]`: the in-process simulated plant ([`PlantTable`], whose keys are
    /// documented in `configs/sim.toml`). Absent means no in-process plant. Ignored by the
    /// daemon when `[devices]` is present (see [`Config::rig_kind`]).
    pub plant: Option<PlantTable>,
    /// `[devices]`: the rig's instruments on serial ports or TCP (a real rig, or `cellsim
    /// serve`'s virtual instruments). Present ⇒ the daemon drives these and ignores
    /// `[plant]`, which is then only read by `cellsim serve`. Default absent.
    pub devices: Option<DevicesConfig>,
}

/// What is wrong with a configuration.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Read {
        /// The file.
        file: String,
        /// Why.
        source: std::io::Error,
    },
    /// Not TOML, or a key unknown, misspelt or of the wrong type.
    #[error("{file}: {message}")]
    Parse {
        /// The file.
        file: String,
        /// toml's message: line, column, key and reason.
        message: String,
    },
    /// A value out of its range.
    #[error("{file}: key `{key}`: {reason}")]
    Invalid {
        /// The file.
        file: String,
        /// Dotted key path.
        key: String,
        /// Why the value is refused.
        reason: String,
    },
}

/// The embedded default configuration: `configs/sim.toml`, the in-process plant in virtual
/// time with the daemon's defaults.
pub const EMBEDDED_DEFAULT: &str = include_str!("../../../configs/sim.toml");

/// Name under which the embedded default appears in messages and logs.
pub const EMBEDDED_NAME: &str = "<embedded configs/sim.toml>";

impl Config {
    /// The embedded default configuration.
    pub fn embedded() -> Result<Config, ConfigError> {
        Config::parse(EMBEDDED_DEFAULT, EMBEDDED_NAME)
    }

    /// Read and validate a configuration file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        Config::load_with_text(Some(path)).map(|(c, _)| c)
    }

    /// The file at `path` (or the embedded default if `None`), validated, with its text
    /// (which goes into the run's log).
    pub fn load_with_text(path: Option<&Path>) -> Result<(Config, String), ConfigError> {
        match path {
            Some(path) => {
                let file = path.display().to_string();
                let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
                    file: file.clone(),
                    source,
                })?;
                Ok((Config::parse(&text, &file)?, text))
            }
            None => Ok((Config::embedded()?, EMBEDDED_DEFAULT.to_string())),
        }
    }

    /// Parse and validate configuration text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Config, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            file: file.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        config
            .validate()
            .map_err(|(key, reason)| ConfigError::Invalid {
                file: file.to_string(),
                key,
                reason,
            })?;
        Ok(config)
    }

    /// What drives a run: `[devices]` if present (then `[plant]` is ignored), else
    /// `[plant]`; neither is a [`ConfigError::Invalid`] naming both tables.
    pub fn rig_kind(&self) -> Result<RigKind, (String, String)> {
        match (&self.devices, &self.plant) {
            (Some(_), _) => Ok(RigKind::Devices),
            (None, Some(_)) => Ok(RigKind::Plant),
            (None, None) => Err((
                "plant".into(),
                "the config has neither a [plant] table (in-process simulated plant) nor a \
                 [devices] table (instruments on serial ports or TCP): nothing to drive"
                    .into(),
            )),
        }
    }

    /// The PID gains this configuration asks for.
    pub fn gains(&self) -> pid::Gains {
        let c = &self.control;
        pid::Gains {
            kp: c.kp,
            ti: if c.ti_s > 0.0 { c.ti_s } else { f64::INFINITY },
            td: c.td_s,
            tf: c.tf_s,
            b: c.b,
            c: 0.0,
            tt: c.tt_s,
            out_min: 0.0,
            out_max: self.limits.amplitude_max_v,
            slew_rate: self.limits.slew_rate_v_per_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_is_valid_and_has_a_plant() {
        let c = Config::embedded().unwrap();
        assert!(c.plant.is_some());
    }

    #[test]
    fn unknown_key_inside_plant_is_refused() {
        let text =
            EMBEDDED_DEFAULT.replace("[plant.shaker]", "[plant.shaker]\nmoving_mas_kg = 1.0");
        let e = Config::parse(&text, "p.toml").unwrap_err();
        assert!(e.to_string().contains("moving_mas_kg"), "{e}");
    }

    #[test]
    fn defaults_are_valid_and_empty_file_gives_defaults() {
        let c = Config::parse("", "empty.toml").unwrap();
        assert_eq!(c, Config::default());
    }

    #[test]
    fn unknown_key_is_refused_with_file_and_key() {
        let e = Config::parse("[control]\nsetpont = 2.3\n", "a.toml").unwrap_err();
        let msg = e.to_string();
        assert!(msg.starts_with("a.toml:"), "{msg}");
        assert!(msg.contains("setpont"), "{msg}");
        assert!(msg.contains("line 2"), "{msg}");
    }

    #[test]
    fn unknown_table_is_refused() {
        let e = Config::parse("[contrl]\nsetpoint = 2.3\n", "a.toml").unwrap_err();
        assert!(e.to_string().contains("contrl"), "{e}");
    }

    #[test]
    fn wrong_type_is_refused() {
        let e = Config::parse("[control]\nsetpoint = \"high\"\n", "b.toml").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("b.toml") && msg.contains("setpoint"), "{msg}");
    }

    /// The three instruments with their defaults, and the watchdog long enough for the
    /// generator's make-safe wait (1.7 s at the default reply timeout).
    pub(super) const DEVICES: &str = r#"
[supervisor]
watchdog_timeout_s = 2.0
[devices.generator]
path = "/dev/ttyUSB0"
[devices.daq]
path = "/dev/ttyACM0"
[devices.trigger]
path = "/dev/ttyACM1"
"#;

    #[test]
    fn devices_take_precedence_over_plant_and_neither_is_an_error() {
        let c = Config::parse(&format!("{EMBEDDED_DEFAULT}\n{DEVICES}"), "d.toml").unwrap();
        assert_eq!(c.rig_kind().unwrap(), RigKind::Devices);
        let d = c.devices.unwrap();
        assert_eq!(d.generator.baud, 9600);
        assert_eq!(d.daq.unwrap().sample_rate_hz, 10240.0);
        assert_eq!(
            Config::embedded().unwrap().rig_kind().unwrap(),
            RigKind::Plant
        );
        let (key, reason) = Config::parse("", "e.toml").unwrap().rig_kind().unwrap_err();
        assert_eq!(key, "plant");
        assert!(reason.contains("[devices]"), "{reason}");
    }

    #[test]
    fn shipped_device_configs_are_valid() {
        for (name, text) in [
            (
                "configs/hil-pty.toml",
                include_str!("../../../configs/hil-pty.toml"),
            ),
            (
                "configs/rig.toml",
                include_str!("../../../configs/rig.toml"),
            ),
            (
                "configs/hil-lockin.toml",
                include_str!("../../../configs/hil-lockin.toml"),
            ),
            (
                "configs/hil-t7.toml",
                include_str!("../../../configs/hil-t7.toml"),
            ),
        ] {
            let c = Config::parse(text, name).unwrap();
            assert_eq!(c.rig_kind().unwrap(), RigKind::Devices, "{name}");
        }
        // The HIL config's DAQ rate is the virtual DAQ's, i.e. its plant's.
        #[cfg(feature = "sim")]
        {
            let c = Config::parse(include_str!("../../../configs/hil-pty.toml"), "hil").unwrap();
            let (plant, devices) = (c.plant.unwrap(), c.devices.unwrap());
            let daq = devices.daq.unwrap();
            assert_eq!(plant.daq.sample_rate_hz, daq.sample_rate_hz);
            assert_eq!(plant.daq.range_v, daq.range_v);
            // The lock-in HIL config: the lock-in is the Γ source, at the plant's frequency.
            let c = Config::parse(include_str!("../../../configs/hil-lockin.toml"), "hil").unwrap();
            let (plant, devices) = (c.plant.unwrap(), c.devices.unwrap());
            assert!(devices.daq.is_none() && devices.trigger.is_none());
            assert!(devices.lockin.is_some());
            assert_eq!(plant.generator.frequency_hz, c.sensor.drive_frequency_hz);
            // The T7 HIL config: the T7 on loopback, its inputs the plant's channels 0 and 1.
            let c = Config::parse(include_str!("../../../configs/hil-t7.toml"), "hil").unwrap();
            let (plant, devices) = (c.plant.unwrap(), c.devices.unwrap());
            assert!(devices.daq.is_none() && devices.trigger.is_none());
            let t7 = devices.t7.unwrap();
            assert!(t7.endpoints().unwrap().command.ip().is_loopback());
            assert_eq!((t7.accel_ain, t7.reference_ain), (0, 1));
            assert_eq!(plant.daq.sample_rate_hz, t7.scan_rate_hz);
            // Its video fired by the T7's own line.
            assert_eq!(t7.trigger_fio, Some(0));
            assert_eq!(c.protocol.video.len(), 1);
        }
    }

    /// The key and reason of a configuration refused by its checks.
    pub(super) fn refused(text: &str) -> (String, String) {
        match Config::parse(text, "x.toml") {
            Err(ConfigError::Invalid { key, reason, .. }) => (key, reason),
            other => panic!("expected a refused value, got {other:?}"),
        }
    }

    #[test]
    fn new_keys_have_their_defaults_and_are_read() {
        let c = Config::parse("", "x.toml").unwrap();
        assert_eq!(c.supervisor.soft_start_timeout_s, 60.0);
        assert_eq!(c.limits.accel_peak_max_g, 10.0);
        assert_eq!(c.control.setpoint_rate_per_s, 0.5);
        assert!(c.recorder.stop_on_failure);
        assert!(c.recorder.fsync);
        let text = "[supervisor]\nsoft_start_timeout_s = 30\n\
                    [limits]\naccel_peak_max_g = 6.5\n\
                    [control]\nsetpoint_rate_per_s = 0.2\n\
                    [recorder]\nstop_on_failure = false\nfsync = false\n";
        let c = Config::parse(text, "x.toml").unwrap();
        assert_eq!(c.supervisor.soft_start_timeout_s, 30.0);
        assert_eq!(c.limits.accel_peak_max_g, 6.5);
        assert_eq!(c.control.setpoint_rate_per_s, 0.2);
        assert!(!c.recorder.stop_on_failure);
        assert!(!c.recorder.fsync);
        // `check-config --resolved` prints the serialised struct: the new keys are in it,
        // and it reads back as the same configuration.
        let resolved = toml::to_string(&c).unwrap();
        for key in [
            "soft_start_timeout_s = 30.0",
            "accel_peak_max_g = 6.5",
            "setpoint_rate_per_s = 0.2",
            "stop_on_failure = false",
            "fsync = false",
        ] {
            assert!(resolved.contains(key), "{key} not in\n{resolved}");
        }
        assert_eq!(Config::parse(&resolved, "resolved.toml").unwrap(), c);
    }

    #[test]
    fn missing_file_names_it() {
        let e = Config::load(Path::new("/nonexistent/x.toml")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/x.toml"), "{e}");
    }
}
