//! The controller maths of shakerd: a discrete two-degree-of-freedom PID controller that a
//! control engineer can trust on a shaker.
//!
//! No I/O, no clock, no allocation: the caller passes the time step to every
//! [`Pid::update`], so the same controller runs in virtual time on the simulated plant and in
//! real time on the rig.
//!
//! - [`gains`]: the [`Gains`] value type (gains, setpoint weights, filter, limits), with units.
//! - [`controller`]: the [`Pid`] state and its update, tracking, modes and retuning.
//! - [`error`]: [`PidError`], returned instead of ever producing a NaN output.
//! - [`relay`]: relay autotuning: the ultimate point from a relay's limit cycle, and PI
//!   gains from it by a named rule.
//!
//! The control law, in the form of Åström & Hägglund (*Advanced PID Control*, 2006, §3.5 and
//! §13), with setpoint `r`, measurement `y`, output `u`:
//!
//! ```text
//! P = kp (b r − y)
//! D = kp td s / (1 + tf s) · (c r − y)            derivative on a weighted error, filtered
//! I = ∫ [ kp/ti (r − y) + (u_applied − v)/tt ] dt  back-calculation anti-windup
//! v = P + I + D,  u = limit(slew(v))
//! ```
//!
//! With `c = 0` the derivative acts on the measurement alone: a setpoint step gives no
//! derivative kick. The integrator tracks the output that was really applied, whether the
//! controller's own amplitude or slew limit cut it or a saturation outside the controller
//! that the caller reports through [`Pid::track`].
#![warn(missing_docs)]
#![forbid(unsafe_code)]

pub mod controller;
pub mod error;
pub mod gains;
pub mod relay;

pub use controller::{Limit, Mode, Output, Pid, Terms};
pub use error::PidError;
pub use gains::Gains;
pub use relay::{LimitCycle, Relay, RelayError, RelaySample, Rule};
