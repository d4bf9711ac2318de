//! The command dialects of the two instruments: which mnemonic sets what, how settings are
//! numbered, and what the bits of the lock-in status register mean. Sources, manual page by
//! manual page, are in `drivers/PROTOCOLS.md` §4.

use std::fmt;

/// Which lock-in amplifier, and so which command dialect.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Model {
    /// Stanford Research Systems SR830 DSP lock-in (outputs numbered from 1, `OUTX 0` needed
    /// before it answers on RS-232, replies end with CR on RS-232).
    Sr830,
    /// Stanford Research Systems SR860 500 kHz DSP lock-in (outputs numbered from 0,
    /// reference source `RSRC`, sensitivity `SCAL`, 16-bit lock-in status register).
    Sr860,
}

impl fmt::Display for Model {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Where the lock-in takes its reference from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ReferenceSource {
    /// The rear/front reference input (the function generator's sync output). SR830
    /// `FMOD 0`, SR860 `RSRC 1`.
    External,
    /// The lock-in's own oscillator (for bench tests without a generator). SR830 `FMOD 1`,
    /// SR860 `RSRC 0`.
    Internal,
}

/// What edge of the external reference signal the lock-in locks to. The same numbering on
/// both models (SR830 `RSLP i`, SR860 `RTRG i`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ReferenceTrigger {
    /// Rising zero crossing of a sine (`0`).
    Sine,
    /// Rising edge of a TTL signal (`1`): a generator's sync output.
    TtlRising,
    /// Falling edge of a TTL signal (`2`).
    TtlFalling,
}

impl ReferenceTrigger {
    fn index(self) -> u32 {
        match self {
            ReferenceTrigger::Sine => 0,
            ReferenceTrigger::TtlRising => 1,
            ReferenceTrigger::TtlFalling => 2,
        }
    }
}

/// Roll-off of the output low-pass filter. The same numbering on both models (`OFSL i`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FilterSlope {
    /// 6 dB/octave (`0`).
    Db6,
    /// 12 dB/octave (`1`).
    Db12,
    /// 18 dB/octave (`2`).
    Db18,
    /// 24 dB/octave (`3`).
    Db24,
}

impl FilterSlope {
    /// The `OFSL` index.
    pub fn index(self) -> u32 {
        match self {
            FilterSlope::Db6 => 0,
            FilterSlope::Db12 => 1,
            FilterSlope::Db18 => 2,
            FilterSlope::Db24 => 3,
        }
    }

    /// The slope in dB per octave.
    pub fn db_per_octave(self) -> u32 {
        6 * (self.index() + 1)
    }
}

/// SR830 `OFLT i`: time constants in seconds, index 0 = 10 µs … 19 = 30 ks.
const SR830_TIME_CONSTANTS_S: [f64; 20] = [
    10e-6, 30e-6, 100e-6, 300e-6, 1e-3, 3e-3, 10e-3, 30e-3, 100e-3, 300e-3, 1.0, 3.0, 10.0, 30.0,
    100.0, 300.0, 1e3, 3e3, 10e3, 30e3,
];

/// SR860 `OFLT i`: time constants in seconds, index 0 = 1 µs … 21 = 30 ks.
const SR860_TIME_CONSTANTS_S: [f64; 22] = [
    1e-6, 3e-6, 10e-6, 30e-6, 100e-6, 300e-6, 1e-3, 3e-3, 10e-3, 30e-3, 100e-3, 300e-3, 1.0, 3.0,
    10.0, 30.0, 100.0, 300.0, 1e3, 3e3, 10e3, 30e3,
];

/// SR830 `SENS i`: full-scale sensitivities in volts, ascending, index 0 = 2 nV … 26 = 1 V.
const SR830_SENSITIVITIES_V: [f64; 27] = [
    2e-9, 5e-9, 10e-9, 20e-9, 50e-9, 100e-9, 200e-9, 500e-9, 1e-6, 2e-6, 5e-6, 10e-6, 20e-6, 50e-6,
    100e-6, 200e-6, 500e-6, 1e-3, 2e-3, 5e-3, 10e-3, 20e-3, 50e-3, 100e-3, 200e-3, 500e-3, 1.0,
];

/// SR860 `SCAL i`: full-scale sensitivities in volts, DEscending, index 0 = 1 V … 27 = 1 nV.
const SR860_SENSITIVITIES_V: [f64; 28] = [
    1.0, 500e-3, 200e-3, 100e-3, 50e-3, 20e-3, 10e-3, 5e-3, 2e-3, 1e-3, 500e-6, 200e-6, 100e-6,
    50e-6, 20e-6, 10e-6, 5e-6, 2e-6, 1e-6, 500e-9, 200e-9, 100e-9, 50e-9, 20e-9, 10e-9, 5e-9, 2e-9,
    1e-9,
];

/// Index of `value` in `table`, allowing for decimal rounding (1 part in 10⁶).
fn index_in(table: &[f64], value: f64) -> Option<u32> {
    if !(value.is_finite() && value > 0.0) {
        return None;
    }
    table
        .iter()
        .position(|&t| (value - t).abs() <= 1e-6 * t)
        .and_then(|i| u32::try_from(i).ok())
}

/// `*ESR?` bit 4 (EXE, execution error: parameter out of range) and bit 5 (CMD, illegal
/// command), at the IEEE 488.2 positions on both models.
pub const ESR_COMMAND_ERRORS: u32 = 0x30;

impl Model {
    /// The model field of its `*IDN?` answer (`SR830`, `SR860`).
    pub fn name(self) -> &'static str {
        match self {
            Model::Sr830 => "SR830",
            Model::Sr860 => "SR860",
        }
    }

    /// The time constants `OFLT` selects, in seconds, in index order.
    pub fn time_constants_s(self) -> &'static [f64] {
        match self {
            Model::Sr830 => &SR830_TIME_CONSTANTS_S,
            Model::Sr860 => &SR860_TIME_CONSTANTS_S,
        }
    }

    /// The full-scale sensitivities the sensitivity command selects, in volts, in index order
    /// (ascending on the SR830, descending on the SR860).
    pub fn sensitivities_v(self) -> &'static [f64] {
        match self {
            Model::Sr830 => &SR830_SENSITIVITIES_V,
            Model::Sr860 => &SR860_SENSITIVITIES_V,
        }
    }

    /// The `OFLT` index of a time constant of `seconds`, if the model has that setting.
    pub fn time_constant_index(self, seconds: f64) -> Option<u32> {
        index_in(self.time_constants_s(), seconds)
    }

    /// The sensitivity index of a full scale of `volts`, if the model has that setting.
    pub fn sensitivity_index(self, volts: f64) -> Option<u32> {
        index_in(self.sensitivities_v(), volts)
    }

    /// The command that makes the instrument answer on RS-232, sent before any query: the
    /// SR830 answers only on the interface `OUTX` selects. The SR860 answers on the interface
    /// that asked, so it has none here.
    pub fn select_rs232(self) -> Option<&'static str> {
        match self {
            Model::Sr830 => Some("OUTX 0"),
            Model::Sr860 => None,
        }
    }

    /// Mnemonic of the reference-source setting.
    pub fn reference_source_mnemonic(self) -> &'static str {
        match self {
            Model::Sr830 => "FMOD",
            Model::Sr860 => "RSRC",
        }
    }

    /// The reference-source index: the two models number it the other way round.
    pub fn reference_source_index(self, source: ReferenceSource) -> u32 {
        match (self, source) {
            (Model::Sr830, ReferenceSource::External) => 0,
            (Model::Sr830, ReferenceSource::Internal) => 1,
            (Model::Sr860, ReferenceSource::Internal) => 0,
            (Model::Sr860, ReferenceSource::External) => 1,
        }
    }

    /// Mnemonic of the external-reference trigger setting.
    pub fn reference_trigger_mnemonic(self) -> &'static str {
        match self {
            Model::Sr830 => "RSLP",
            Model::Sr860 => "RTRG",
        }
    }

    /// Mnemonic of the sensitivity setting.
    pub fn sensitivity_mnemonic(self) -> &'static str {
        match self {
            Model::Sr830 => "SENS",
            Model::Sr860 => "SCAL",
        }
    }

    /// The `OUTP?` index of R (SR830 numbers X, Y, R, θ from 1, the SR860 from 0).
    pub fn r_output_index(self) -> u32 {
        match self {
            Model::Sr830 => 3,
            Model::Sr860 => 2,
        }
    }

    /// The `SNAP?` query for R and the reference frequency, taken at the same instant.
    /// SR830: R = 3, reference frequency = 9. SR860: R = 2, external reference frequency = 16
    /// (internal = 15, used with the internal reference).
    pub fn snapshot_query(self, source: ReferenceSource) -> &'static str {
        match (self, source) {
            (Model::Sr830, _) => "SNAP? 3,9",
            (Model::Sr860, ReferenceSource::External) => "SNAP? 2,16",
            (Model::Sr860, ReferenceSource::Internal) => "SNAP? 2,15",
        }
    }

    /// Largest value of the lock-in status register (`LIAS?`): a byte on the SR830, 16 bits
    /// on the SR860.
    pub fn status_max(self) -> u32 {
        match self {
            Model::Sr830 => 0xFF,
            Model::Sr860 => 0xFFFF,
        }
    }

    /// The `*ESR?`-checked, read-back settings that put the instrument in `setup`'s state,
    /// in the order they must be sent: the time constant last, because the SR830 raises a
    /// time constant below the minimum its slope and gain allow when those change.
    pub fn settings(self, setup: &Setup) -> [Setting; 6] {
        let set = |mnemonic: &'static str, value: u32| Setting { mnemonic, value };
        [
            set(
                self.reference_source_mnemonic(),
                self.reference_source_index(setup.reference),
            ),
            set(
                self.reference_trigger_mnemonic(),
                setup.reference_trigger.index(),
            ),
            set("HARM", 1),
            set(self.sensitivity_mnemonic(), setup.sensitivity_index),
            set("OFSL", setup.filter_slope.index()),
            set("OFLT", setup.time_constant_index),
        ]
    }

    /// Bits of the error status byte (`ERRS?`) that make the instrument unfit to measure:
    /// the SR830's RAM (2), ROM (4) and DSP (6) self-test failures. The SR860's bits concern
    /// its clock input and interfaces; none is fatal to an RS-232 reading.
    pub fn fatal_error_bits(self) -> u32 {
        match self {
            Model::Sr830 => 0x54,
            Model::Sr860 => 0,
        }
    }

    /// Names of the bits set in an error status byte (`ERRS?`).
    pub fn error_status_names(self, bits: u32) -> Vec<&'static str> {
        let names: [&str; 8] = match self {
            Model::Sr830 => [
                "",
                "battery backup",
                "RAM",
                "",
                "ROM",
                "GPIB fast transfer",
                "DSP",
                "math",
            ],
            Model::Sr860 => [
                "10 MHz clock input",
                "battery backup",
                "",
                "",
                "VXI-11",
                "GPIB fast transfer",
                "USB device",
                "USB host",
            ],
        };
        (0..8)
            .filter(|&b| bits & (1 << b) != 0)
            .map(|b| match names[b] {
                "" => "unused bit",
                name => name,
            })
            .collect()
    }

    /// What the lock-in status register (`LIAS?`) says. Never panics; unknown bits stay in
    /// [`StatusFlags::bits`].
    pub fn decode_status(self, bits: u32) -> StatusFlags {
        let bit = |n: u32| bits & (1 << n) != 0;
        match self {
            // SR830: 0 INPUT/RESRV, 1 FILTR, 2 OUTPT, 3 UNLK, 4 RANGE, 5 TC, 6 TRIG.
            Model::Sr830 => StatusFlags {
                bits,
                input_overload: bit(0),
                filter_overload: bit(1),
                output_overload: bit(2),
                reference_unlock: bit(3),
                frequency_range_changed: bit(4),
                time_constant_changed: bit(5),
            },
            // SR860: 0 CH1 output overload, 1 CH2 output overload, 3 UNLK, 4 input range
            // overload, 5 sync filter frequency out of range, 6 sync filter overload,
            // 7 data storage triggered, 8–11 data-channel display scale overloads, 12–14
            // screen capture / scan events.
            Model::Sr860 => StatusFlags {
                bits,
                input_overload: bit(4),
                filter_overload: bit(6),
                output_overload: bit(0) || bit(1),
                reference_unlock: bit(3),
                frequency_range_changed: false,
                time_constant_changed: false,
            },
        }
    }
}

/// The set-up, as indices of the instrument's tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Setup {
    /// Reference source.
    pub reference: ReferenceSource,
    /// External reference trigger.
    pub reference_trigger: ReferenceTrigger,
    /// Sensitivity index (model-specific numbering).
    pub sensitivity_index: u32,
    /// Filter slope.
    pub filter_slope: FilterSlope,
    /// Time-constant index (model-specific numbering).
    pub time_constant_index: u32,
}

/// One setting: `<mnemonic> <value>` sets it, `<mnemonic>?` reads it back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Setting {
    /// The four-letter mnemonic.
    pub mnemonic: &'static str,
    /// The index to set.
    pub value: u32,
}

impl Setting {
    /// The command that sets it.
    pub fn command(&self) -> String {
        format!("{} {}", self.mnemonic, self.value)
    }

    /// The query that reads it back.
    pub fn query(&self) -> String {
        format!("{}?", self.mnemonic)
    }
}

/// The lock-in status register, decoded. Reading the register clears it on both models, so
/// each reading's flags cover the time since the previous reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StatusFlags {
    /// The register as read.
    pub bits: u32,
    /// Signal input (or SR830 input amplifier / reserve) overload: the SR830's INPUT/RESRV
    /// bit, the SR860's input-range overload. A fault.
    pub input_overload: bool,
    /// Low-pass filter overload: the SR830's time-constant filter (FILTR), the SR860's sync
    /// filter. A fault.
    pub filter_overload: bool,
    /// Output over full scale (the configured sensitivity): the SR830's OUTPT, the SR860's
    /// CH1 or CH2 output. A fault.
    pub output_overload: bool,
    /// The reference phase-locked loop lost the external reference. A fault.
    pub reference_unlock: bool,
    /// SR830 only: the detection frequency crossed the 200 Hz range boundary (RANGE).
    /// Information.
    pub frequency_range_changed: bool,
    /// SR830 only: the instrument changed the time constant by itself (TC). Information.
    pub time_constant_changed: bool,
}

impl StatusFlags {
    /// Any overload the reading cannot be trusted through.
    pub fn overloaded(&self) -> bool {
        self.input_overload || self.filter_overload || self.output_overload
    }

    /// The fault these flags amount to, if any: an unlock first (without the reference
    /// there is no measurement at all), then an overload.
    pub fn fault(&self) -> Option<Fault> {
        if self.reference_unlock {
            Some(Fault::ReferenceUnlock)
        } else if self.overloaded() {
            Some(Fault::Overload)
        } else {
            None
        }
    }

    /// Names of the fault flags that are set, for messages.
    pub fn fault_names(&self) -> Vec<&'static str> {
        [
            (self.reference_unlock, "reference unlock"),
            (self.input_overload, "input overload"),
            (self.filter_overload, "filter overload"),
            (self.output_overload, "output overload"),
        ]
        .into_iter()
        .filter_map(|(set, name)| set.then_some(name))
        .collect()
    }
}

/// A condition of the lock-in that makes its reading unusable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Fault {
    /// The reference is not locked: R is not the amplitude at the drive frequency.
    ReferenceUnlock,
    /// Input, filter or output overload: R is clipped or distorted.
    Overload,
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Fault::ReferenceUnlock => "reference unlocked",
            Fault::Overload => "overload",
        })
    }
}
