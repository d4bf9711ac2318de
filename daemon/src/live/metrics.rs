//! `GET /metrics`: the run in the Prometheus text format (prometheus-client), read at each
//! scrape from what the control thread and the recorder share. Served on the dashboard's
//! server (the same view rules as the page: the Host check on loopback, the token off it),
//! and on a port of its own with `api.metrics` ([`serve`]): without the live view, and in
//! `shakerd serve`, where it outlives the runs and adds the service's own metrics.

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

/// Where a scrape finds the run.
#[derive(Clone)]
pub enum Source {
    /// One run (`shakerd run`).
    Run(Arc<Shared>),
    /// `shakerd serve`: the run in progress, if any, and the service.
    Service(Arc<crate::serve::Service>),
}

/// What a scrape reads.
struct Run {
    source: Source,
    out_dir: PathBuf,
}

impl std::fmt::Debug for Run {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Run")
            .field("out_dir", &self.out_dir)
            .finish()
    }
}

fn gauge(e: &mut DescriptorEncoder, name: &str, help: &str, v: f64) -> std::fmt::Result {
    let g = ConstGauge::new(v);
    g.encode(e.encode_descriptor(name, help, None, g.metric_type())?)
}

fn counter(e: &mut DescriptorEncoder, name: &str, help: &str, v: u64) -> std::fmt::Result {
    let c = ConstCounter::new(v);
    c.encode(e.encode_descriptor(name, help, None, c.metric_type())?)
}

/// A one-hot gauge family: `name{label="value"} 1`.
fn one_hot(
    e: &mut DescriptorEncoder,
    name: &str,
    help: &str,
    label: &str,
    value: &str,
) -> std::fmt::Result {
    let mut m = e.encode_descriptor(name, help, None, MetricType::Gauge)?;
    m.encode_family(&[(label, value)])?.encode_gauge(&1i64)
}

impl Collector for Run {
    fn encode(&self, mut e: DescriptorEncoder) -> std::fmt::Result {
        if let Some(free) = crate::record::disk_free_bytes(&self.out_dir) {
            gauge(
                &mut e,
                "disk_free_bytes",
                "Free space for the log's directory",
                free as f64,
            )?;
        }
        let shared = match &self.source {
            Source::Run(shared) => Some(shared.clone()),
            Source::Service(service) => {
                let v = service.metrics_view();
                one_hot(
                    &mut e,
                    "service_state",
                    "shakerd serve: idle, running or stopping (1 for the current one)",
                    "state",
                    v.state,
                )?;
                gauge(
                    &mut e,
                    "queued_runs",
                    "shakerd serve: runs waiting in the queue",
                    v.queued as f64,
                )?;
                {
                    let mut m = e.encode_descriptor(
                        "runs_finished",
                        "shakerd serve: runs ended, by ending",
                        None,
                        MetricType::Counter,
                    )?;
                    for (ending, n) in &v.endings {
                        m.encode_family(&[("ending", *ending)])?
                            .encode_counter::<NoLabelSet, _, u64>(n, None)?;
                    }
                }
                v.current
            }
        };
        match shared {
            Some(shared) => encode_run(&shared, e),
            None => Ok(()),
        }
    }
}

/// The metrics of the run whose state is `shared`.
fn encode_run(shared: &Shared, mut e: DescriptorEncoder) -> std::fmt::Result {
    {
        let s = shared.status_snapshot();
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
        one_hot(
            &mut e,
            "phase",
            "Supervisor phase (1 for the current one)",
            "phase",
            s.phase,
        )?;
        one_hot(
            &mut e,
            "mode",
            "PID mode (1 for the current one)",
            "mode",
            s.mode,
        )?;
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
            shared.recorder_bytes.load(Ordering::Relaxed),
        )?;
        let lat = &shared.latency;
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

/// The registry of a run (or a service): every metric named `shakerd_…`.
pub fn registry(source: Source, out_dir: PathBuf) -> Registry {
    let mut r = Registry::with_prefix("shakerd");
    r.register_collector(Box::new(Run { source, out_dir }));
    r
}

/// Bind `api.metrics`'s port (before the run touches the drive or creates its log).
pub fn bind(addr: std::net::SocketAddr) -> anyhow::Result<std::net::TcpListener> {
    use anyhow::Context as _;
    let l = std::net::TcpListener::bind(addr)
        .with_context(|| format!("api.metrics: binding {addr} for /metrics"))?;
    l.set_nonblocking(true)
        .context("api.metrics: setting the listener non-blocking")?;
    Ok(l)
}

/// Serve `GET /metrics` on `listener` (its own port, `api.metrics`) until `stop`. Read
/// only: the same text as the dashboard's `/metrics`.
pub async fn serve(
    listener: std::net::TcpListener,
    registry: Arc<Registry>,
    stop: tokio_util::sync::CancellationToken,
) {
    use axum::routing::get;
    let addr = listener.local_addr().ok();
    let listener = match tokio::net::TcpListener::from_std(listener) {
        Ok(l) => l,
        Err(e) => {
            tracing::error!("api.metrics: registering the listener failed: {e}");
            return;
        }
    };
    let app = axum::Router::new().route(
        "/metrics",
        get(move || {
            let registry = registry.clone();
            async move { response(&registry) }
        }),
    );
    if let Some(a) = addr {
        tracing::info!("metrics: http://{a}/metrics");
    }
    if let Err(e) = axum::serve(listener, app)
        .with_graceful_shutdown(stop.cancelled_owned())
        .await
    {
        tracing::error!("api.metrics: the server failed: {e}");
    }
}

/// The HTTP answer to `GET /metrics`.
pub(super) fn response(registry: &Registry) -> axum::response::Response {
    use axum::response::IntoResponse as _;
    (
        [(
            axum::http::header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        render(registry),
    )
        .into_response()
}

/// The text exposition of `registry`.
fn render(registry: &Registry) -> String {
    let mut out = String::new();
    if let Err(e) = prometheus_client::encoding::text::encode(&mut out, registry) {
        tracing::warn!("live view: encoding /metrics failed: {e}");
    }
    out
}
