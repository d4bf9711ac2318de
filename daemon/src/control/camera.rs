//! The camera trigger scheduler: a video is `pairs` pairs of pulses δt apart every Δt,
//! armed on the trigger box in one pattern; every pulse the box reports is logged with its
//! commanded and acknowledged time.

use drivers::{FiredTrigger, TriggerOutput, TriggerPattern};

use crate::config::{CameraConfig, VideoWindow};
use crate::record::records::TriggerRecord;

/// A video in progress.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActiveVideo {
    /// Video number in the run.
    pub video: u32,
    /// The armed pattern.
    pub pattern: TriggerPattern,
    /// Pulses acknowledged so far.
    pub acknowledged: u32,
}

/// What happened to a video, for the event log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VideoOutcome {
    /// Video number.
    pub video: u32,
    /// Pulses commanded.
    pub commanded: u32,
    /// Pulses acknowledged.
    pub acknowledged: u32,
    /// Whether it was cut short by a stop.
    pub stopped: bool,
}

/// Schedules the videos of a run.
#[derive(Debug, Clone)]
pub struct CameraScheduler {
    cfg: CameraConfig,
    windows: Vec<VideoWindow>,
    next_window: usize,
    active: Option<ActiveVideo>,
    videos: u32,
    fired: Vec<FiredTrigger>,
    /// Pulses logged over the run.
    pub logged: u64,
}

impl CameraScheduler {
    /// A scheduler for the protocol's `windows` (sorted here by start).
    pub fn new(cfg: &CameraConfig, windows: &[VideoWindow]) -> CameraScheduler {
        let mut windows = windows.to_vec();
        windows.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
        CameraScheduler {
            cfg: cfg.clone(),
            windows,
            next_window: 0,
            active: None,
            videos: 0,
            fired: Vec::with_capacity(4096),
            logged: 0,
        }
    }

    /// The video in progress.
    pub fn active(&self) -> Option<ActiveVideo> {
        self.active
    }

    /// The pattern of a video of `duration_s` starting `lead_s` after `now_s`: as many
    /// whole periods as fit, capped by the camera's memory.
    pub fn pattern(&self, now_s: f64, duration_s: f64) -> TriggerPattern {
        let d = duration_s.min(self.cfg.max_video_s).max(0.0);
        let pairs = ((d / self.cfg.period_s) + 1e-9).floor().max(1.0) as u32;
        TriggerPattern {
            start_s: now_s + self.cfg.lead_s,
            pair_spacing_s: self.cfg.pair_spacing_s,
            period_s: self.cfg.period_s,
            pairs,
        }
    }

    /// Start a video now (replacing one in progress, whose outcome is returned).
    pub fn start<T: TriggerOutput>(
        &mut self,
        now_s: f64,
        duration_s: f64,
        trigger: &mut T,
    ) -> Result<(TriggerPattern, Option<VideoOutcome>), T::Error> {
        let previous = self.active.take().map(|a| outcome(a, true));
        let pattern = self.pattern(now_s, duration_s);
        trigger.arm(&pattern)?;
        self.active = Some(ActiveVideo {
            video: self.videos,
            pattern,
            acknowledged: 0,
        });
        self.videos += 1;
        Ok((pattern, previous))
    }

    /// Stop the video in progress.
    pub fn stop<T: TriggerOutput>(
        &mut self,
        trigger: &mut T,
    ) -> Result<Option<VideoOutcome>, T::Error> {
        match self.active.take() {
            Some(a) => {
                trigger.disarm()?;
                Ok(Some(outcome(a, true)))
            }
            None => Ok(None),
        }
    }

    /// Protocol windows due at protocol time `protocol_t_s` that have not started yet:
    /// returns the duration of the next one to start, if any.
    pub fn due_window(&mut self, protocol_t_s: f64) -> Option<f64> {
        let w = self.windows.get(self.next_window)?;
        if protocol_t_s >= w.start_s {
            self.next_window += 1;
            Some(w.duration_s)
        } else {
            None
        }
    }

    /// Collect the pulses the box fired, calling `log` for each; returns the outcome of a
    /// video that completed (device time `now_s` past its last pulse and all acknowledged,
    /// or past it by more than one period).
    pub fn poll<T: TriggerOutput>(
        &mut self,
        now_s: f64,
        trigger: &mut T,
        mut log: impl FnMut(TriggerRecord),
    ) -> Result<Option<VideoOutcome>, T::Error> {
        self.fired.clear();
        trigger.poll_fired(&mut self.fired)?;
        let Some(active) = self.active.as_mut() else {
            return Ok(None);
        };
        for f in &self.fired {
            log(TriggerRecord {
                video: active.video,
                pulse: f.pulse,
                commanded_s: active.pattern.pulse_time(f.pulse),
                acknowledged_s: f.device_time_s,
            });
            active.acknowledged += 1;
            self.logged += 1;
        }
        let pulses = active.pattern.pulses();
        let last = active.pattern.pulse_time(pulses.saturating_sub(1));
        let complete =
            active.acknowledged >= pulses || now_s > last + self.cfg.period_s.max(self.cfg.lead_s);
        if complete {
            let a = *active;
            self.active = None;
            return Ok(Some(outcome(a, false)));
        }
        Ok(None)
    }
}

fn outcome(a: ActiveVideo, stopped: bool) -> VideoOutcome {
    VideoOutcome {
        video: a.video,
        commanded: a.pattern.pulses(),
        acknowledged: a.acknowledged,
        stopped,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pattern_fits_whole_periods_and_the_camera_memory() {
        let c = CameraScheduler::new(&CameraConfig::default(), &[]);
        let p = c.pattern(1.0, 2.0);
        assert_eq!(p.pairs, 10);
        assert_eq!(p.pulses(), 20);
        assert!((p.pulse_time(1) - p.pulse_time(0) - 0.004).abs() < 1e-12);
        assert!((p.pulse_time(2) - p.pulse_time(0) - 0.2).abs() < 1e-12);
        assert_eq!(c.pattern(0.0, 1000.0).pairs, 1500);
    }
}
