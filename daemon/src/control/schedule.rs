//! The setpoint schedule of a run, built from its `[protocol]` (protocols as data).
//!
//! A schedule is a list of linear segments of the Γ setpoint in protocol time (seconds on
//! the device clock from the end of the soft start). Holding is a segment whose ends are
//! equal; the paper's "settle at Γ_f, then jump" is two holds.

use crate::config::{ProtocolConfig, Step};

/// One linear piece of the setpoint.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Segment {
    t0: f64,
    t1: f64,
    from: f64,
    to: f64,
}

/// Setpoint as a function of protocol time.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    segments: Vec<Segment>,
    hold: f64,
    open_ended: bool,
}

impl Schedule {
    /// The schedule of `protocol`; an empty protocol holds `setpoint` forever.
    pub fn from_config(protocol: &ProtocolConfig, setpoint: f64) -> Schedule {
        let mut segments = Vec::new();
        let mut t = 0.0;
        let mut current = setpoint;
        let hold = |segments: &mut Vec<Segment>, t: &mut f64, g: f64, d: f64| {
            segments.push(Segment {
                t0: *t,
                t1: *t + d,
                from: g,
                to: g,
            });
            *t += d;
        };
        for step in &protocol.step {
            match *step {
                Step::Hold { gamma, duration_s } => {
                    hold(&mut segments, &mut t, gamma, duration_s);
                    current = gamma;
                }
                Step::Ramp { gamma, duration_s } => {
                    segments.push(Segment {
                        t0: t,
                        t1: t + duration_s,
                        from: current,
                        to: gamma,
                    });
                    t += duration_s;
                    current = gamma;
                }
                Step::SettleThenJump {
                    settle_gamma,
                    settle_s,
                    gamma,
                    duration_s,
                } => {
                    hold(&mut segments, &mut t, settle_gamma, settle_s);
                    hold(&mut segments, &mut t, gamma, duration_s);
                    current = gamma;
                }
            }
        }
        Schedule {
            open_ended: segments.is_empty(),
            segments,
            hold: current,
        }
    }

    /// A schedule that ramps linearly from `from` to `to` over `duration_s` (0 = a step),
    /// then holds `to` forever (operator commands).
    pub fn ramp_then_hold(from: f64, to: f64, duration_s: f64) -> Schedule {
        let segments = if duration_s > 0.0 {
            vec![Segment {
                t0: 0.0,
                t1: duration_s,
                from,
                to,
            }]
        } else {
            Vec::new()
        };
        Schedule {
            segments,
            hold: to,
            open_ended: true,
        }
    }

    /// The setpoint at protocol time 0: what the soft start ramps to.
    pub fn initial(&self) -> f64 {
        self.segments.first().map_or(self.hold, |s| s.from)
    }

    /// End of the last segment, in s of protocol time; infinite for a schedule that holds
    /// forever (an empty protocol, an operator's command).
    pub fn end_s(&self) -> f64 {
        if self.open_ended {
            f64::INFINITY
        } else {
            self.segments.last().map_or(0.0, |s| s.t1)
        }
    }

    /// The setpoint at protocol time `t_s`; `None` once the schedule has ended.
    pub fn at(&self, t_s: f64) -> Option<f64> {
        if t_s >= self.end_s() {
            return None;
        }
        for s in &self.segments {
            if t_s < s.t1 {
                let f = if s.t1 > s.t0 {
                    ((t_s - s.t0) / (s.t1 - s.t0)).clamp(0.0, 1.0)
                } else {
                    1.0
                };
                return Some(s.from + f * (s.to - s.from));
            }
        }
        Some(self.hold)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_protocol_holds_forever() {
        let s = Schedule::from_config(&ProtocolConfig::default(), 2.3);
        assert_eq!(s.initial(), 2.3);
        assert_eq!(s.at(1e9), Some(2.3));
        assert!(s.end_s().is_infinite());
    }

    #[test]
    fn steps_follow_each_other() {
        let p = ProtocolConfig {
            step: vec![
                Step::SettleThenJump {
                    settle_gamma: 2.0,
                    settle_s: 10.0,
                    gamma: 2.4,
                    duration_s: 5.0,
                },
                Step::Ramp {
                    gamma: 2.6,
                    duration_s: 10.0,
                },
                Step::Hold {
                    gamma: 2.2,
                    duration_s: 1.0,
                },
            ],
            video: vec![],
        };
        let s = Schedule::from_config(&p, 2.3);
        assert_eq!(s.initial(), 2.0);
        assert_eq!(s.at(9.99), Some(2.0));
        assert_eq!(s.at(10.0), Some(2.4));
        assert!((s.at(20.0).unwrap() - 2.5).abs() < 1e-12);
        assert_eq!(s.at(25.5), Some(2.2));
        assert_eq!(s.end_s(), 26.0);
        assert_eq!(s.at(26.0), None);
    }

    #[test]
    fn operator_ramp_then_hold() {
        let s = Schedule::ramp_then_hold(2.0, 3.0, 4.0);
        assert_eq!(s.at(2.0), Some(2.5));
        assert_eq!(s.at(100.0), Some(3.0));
        let step = Schedule::ramp_then_hold(2.0, 3.0, 0.0);
        assert_eq!(step.at(0.0), Some(3.0));
    }
}
