//! The I/O off the control thread: the sample source of a paced run on its thread behind a
//! ring, the drive output and the trigger box each on their own thread behind a mailbox,
//! and the watchdog that makes the drive safe when the control thread stalls.

pub mod drive;
pub mod source;
pub mod trigger;
pub mod watchdog;
