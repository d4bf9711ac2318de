//! `[camera]`: the trigger pattern of a video.

use serde::{Deserialize, Serialize};

/// `[camera]`: the pattern of a video (the paper's protocol by default).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Spacing of the two frames of a pair (δt), in s. Default 0.004 s.
    pub pair_spacing_s: f64,
    /// Spacing of successive pairs (Δt), in s. Default 0.2 s.
    pub period_s: f64,
    /// Longest video the camera's memory holds, in s. Default 300 s.
    pub max_video_s: f64,
    /// Delay from the command to the first trigger, in s of device time. Default 0.01 s.
    pub lead_s: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            pair_spacing_s: 0.004,
            period_s: 0.2,
            max_video_s: 300.0,
            lead_s: 0.01,
        }
    }
}
