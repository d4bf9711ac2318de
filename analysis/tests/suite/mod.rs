mod csv;
mod histogram;
mod kinetic;
mod lifetime;
mod report;
mod savgol;
mod telegraph;
mod util;
