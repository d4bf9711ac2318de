//! A virtual camera trigger box (`drivers/PROTOCOLS.md` §2) over a trigger output, counting
//! ticks of the virtual DAQ's sample clock.

use drivers::{FiredTrigger, TriggerOutput, TriggerPattern};

/// The virtual trigger box's state: the tick rate and origin it shares with the virtual DAQ.
#[derive(Debug, Clone)]
pub struct VirtualTriggerBox {
    rate_hz: f64,
    fired: Vec<FiredTrigger>,
    /// Reports sent.
    pub reported: u64,
}

impl VirtualTriggerBox {
    /// A box counting ticks at `rate_hz` (the DAQ's sample rate).
    pub fn new(rate_hz: f64) -> VirtualTriggerBox {
        VirtualTriggerBox {
            rate_hz,
            fired: Vec::new(),
            reported: 0,
        }
    }

    /// Handle a command line; `origin` is the source sample index of DAQ tick 0. Returns the
    /// reply line.
    pub fn handle<T: TriggerOutput>(&mut self, line: &str, origin: u64, output: &mut T) -> String {
        let words: Vec<&str> = line.split_ascii_whitespace().collect();
        let reply = match words.as_slice() {
            ["*IDN?"] => "IDN shakerd,virtual-trigger-box,0,1.0".to_owned(),
            ["DISARM"] => match output.disarm() {
                Ok(()) => "OK".into(),
                Err(e) => format!("ERR {e}"),
            },
            ["ARM", start, spacing, period, pairs] => {
                match (
                    start.parse::<u64>(),
                    spacing.parse::<u64>(),
                    period.parse::<u64>(),
                    pairs.parse::<u32>(),
                ) {
                    (Ok(start), Ok(spacing), Ok(period), Ok(pairs))
                        if 0 < spacing && spacing < period =>
                    {
                        let pattern = TriggerPattern {
                            start_s: (start + origin) as f64 / self.rate_hz,
                            pair_spacing_s: spacing as f64 / self.rate_hz,
                            period_s: period as f64 / self.rate_hz,
                            pairs,
                        };
                        match output.arm(&pattern) {
                            Ok(()) => "OK".into(),
                            Err(e) => format!("ERR {e}"),
                        }
                    }
                    _ => "ERR bad pattern".into(),
                }
            }
            _ => "ERR unknown command".into(),
        };
        reply + "\n"
    }

    /// Collect fired pulses from `output` as `FIRED` lines appended to `out`.
    pub fn poll<T: TriggerOutput>(
        &mut self,
        origin: u64,
        output: &mut T,
        out: &mut Vec<u8>,
    ) -> Result<(), T::Error> {
        output.poll_fired(&mut self.fired)?;
        for f in self.fired.drain(..) {
            let tick = (f.device_time_s * self.rate_hz).round() as u64;
            out.extend_from_slice(
                format!("FIRED {} {}\n", f.pulse, tick.saturating_sub(origin)).as_bytes(),
            );
            self.reported += 1;
        }
        Ok(())
    }
}
