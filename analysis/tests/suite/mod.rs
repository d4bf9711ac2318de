mod csv;
mod histogram;
mod kinetic;
mod lifetime;
#[cfg(feature = "plots")]
mod plots;
mod report;
mod savgol;
mod sweep;
#[cfg(feature = "plots")]
mod sweep_plots;
mod telegraph;
mod util;
