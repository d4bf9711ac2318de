//! `GET /metrics` on the dashboard's server: the run in the Prometheus text format
//! (prometheus-client), read at each scrape from what the control thread and the recorder
//! share. The same view rules as the page (the Host check on loopback, the token off it).

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;

use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, EncodeMetric, NoLabelSet};
use prometheus_client::metrics::counter::ConstCounter;
use prometheus_client::metrics::gauge::ConstGauge;
use prometheus_client::metrics::MetricType;
use prometheus_client::registry::Registry;

use crate::control::Shared;
use crate::control::LATENCY_BOUNDS_S;

/// What a scrape reads.
#[derive(Debug)]
struct Run {
    shared: Arc<Shared>,
    out_dir: PathBuf,
}

fn gauge(e: &mut DescriptorEncoder, name: &str, help: &str, v: f64) -> std::fmt::Result {
    let g = ConstGauge::new(v);
    g.encode(e.encode_descriptor(name, help, None, g.metric_type())?)
}

fn counter(e: &mut DescriptorEncoder, name: &str, help: &str, v: u64) -> std::fmt::Result {
    let c = ConstCounter::new(v);
    c.encode(e.encode_descriptor(name, help, None, c.metric_type())?)
}

impl Collector for Run {
    fn encode(&self, mut e: DescriptorEncoder) -> std::fmt::Result {
        let s = self.shared.status_snapshot();
        gauge(&mut e, "gamma", "Last measured Γ = Aω²/g", s.gamma)?;
        gauge(&mut e, "setpoint", "Setpoint Γ in force", s.setpoint)?;
        gauge(
            &mut e,
            "drive_volts",
            "Drive amplitude at the amplifier input, V peak",
            s.drive_v,
        )?;
        gauge(
            &mut e,
            "device_time_seconds",
            "Device time of the run",
            s.t_s,
        )?;
        gauge(
            &mut e,
            "video_active",
            "1 while a camera video runs",
            f64::from(u8::from(s.video_active)),
        )?;
        {
            let m = e.encode_descriptor(
                "phase",
                "Supervisor phase (1 for the current one)",
                None,
                MetricType::Gauge,
            )?;
            let mut m = m;
            m.encode_family(&[("phase", s.phase)])?
                .encode_gauge(&1i64)?;
        }
        {
            let mut m = e.encode_descriptor(
                "mode",
                "PID mode (1 for the current one)",
                None,
                MetricType::Gauge,
            )?;
            m.encode_family(&[("mode", s.mode)])?.encode_gauge(&1i64)?;
        }
        counter(&mut e, "cycles", "Drive cycles measured", s.cycles)?;
        counter(&mut e, "pid_updates", "PID updates", s.pid_updates)?;
        counter(
            &mut e,
            "dropped_samples",
            "Samples lost before the control thread",
            s.dropped_samples,
        )?;
        counter(
            &mut e,
            "dropped_records",
            "Records dropped on the way to the log",
            s.dropped_records,
        )?;
        counter(&mut e, "outages", "Devices lost", s.outages)?;
        counter(
            &mut e,
            "reconnects",
            "Devices reopened after an outage",
            s.reconnects,
        )?;
        counter(
            &mut e,
            "recorder_bytes",
            "Bytes written to the run's MCAP files",
            self.shared.recorder_bytes.load(Ordering::Relaxed),
        )?;
        if let Some(free) = crate::record::disk_free_bytes(&self.out_dir) {
            gauge(
                &mut e,
                "disk_free_bytes",
                "Free space for the log's directory",
                free as f64,
            )?;
        }
        let lat = &self.shared.latency;
        let counts: Vec<u64> = lat
            .counts
            .iter()
            .map(|c| c.load(Ordering::Relaxed))
            .collect();
        let buckets: Vec<(f64, u64)> = LATENCY_BOUNDS_S
            .iter()
            .copied()
            .chain([f64::INFINITY])
            .zip(counts.iter().copied())
            .collect();
        let mut m = e.encode_descriptor(
            "control_latency_seconds",
            "Last sample of a cycle to the drive command",
            None,
            MetricType::Histogram,
        )?;
        m.encode_histogram::<NoLabelSet>(
            lat.sum_ns.load(Ordering::Relaxed) as f64 * 1e-9,
            counts.iter().sum(),
            &buckets,
            None,
        )
    }
}

/// The registry of a run: every metric named `shakerd_…`.
pub(super) fn registry(shared: Arc<Shared>, out_dir: PathBuf) -> Registry {
    let mut r = Registry::with_prefix("shakerd");
    r.register_collector(Box::new(Run { shared, out_dir }));
    r
}

/// The text exposition of `registry`.
pub(super) fn render(registry: &Registry) -> String {
    let mut out = String::new();
    if let Err(e) = prometheus_client::encoding::text::encode(&mut out, registry) {
        tracing::warn!("live view: encoding /metrics failed: {e}");
    }
    out
}
