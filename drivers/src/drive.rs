//! The drive output: the sine that goes to the power amplifier.

use crate::error::Error;

/// A sine drive whose amplitude the controller sets.
///
/// The amplitude is the *real* peak voltage at the amplifier input, whatever load setting the
/// instrument uses internally (a driver for a generator set to 50 Ω that drives a
/// high-impedance input must halve what it programs). The frequency is fixed by the
/// instrument's configuration; the controller only moves the amplitude.
pub trait DriveOutput {
    /// The driver's error type.
    type Error: Error;

    /// Command a drive amplitude, in volts peak at the amplifier input, effective as soon as
    /// the device allows. Negative or non-finite values are an
    /// [`ErrorKind::InvalidArgument`](crate::ErrorKind::InvalidArgument) error.
    fn set_amplitude(&mut self, volts_peak: f64) -> Result<(), Self::Error>;

    /// Put the output in its safe state. The default commands zero amplitude; drivers that
    /// can switch the output off do that as well.
    fn make_safe(&mut self) -> Result<(), Self::Error> {
        self.set_amplitude(0.0)
    }
}

impl<T: DriveOutput + ?Sized> DriveOutput for &mut T {
    type Error = T::Error;

    fn set_amplitude(&mut self, volts_peak: f64) -> Result<(), Self::Error> {
        T::set_amplitude(self, volts_peak)
    }

    fn make_safe(&mut self) -> Result<(), Self::Error> {
        T::make_safe(self)
    }
}
