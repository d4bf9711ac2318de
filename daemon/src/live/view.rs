//! `shakerd view LOG|DIR`: the dashboard page on a finished run, read with the log reader
//! ([`crate::replay::read_log`]): the whole run's Γ, setpoint, V_s with K_V and latency, its
//! events and triggers, and a slider to scrub through it. Read-only (no commands), on a
//! loopback address.

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use axum::extract::State;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::Deserialize;

use super::dashboard::{asset, host_name, page, refuse};
use crate::replay::{read_log, resolve_files, Filter, LogEvent};

/// `shakerd view`.
#[derive(Debug, Clone, clap::Args)]
pub struct ViewArgs {
    /// The log: one MCAP file, or a run's rotated files (a directory or several files).
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Loopback address to serve on.
    #[arg(long, default_value_t = IpAddr::V4(Ipv4Addr::LOCALHOST))]
    pub address: IpAddr,
    /// TCP port; 0 = any free one (the URL is printed).
    #[arg(long, default_value_t = 8080)]
    pub port: u16,
    /// Most `/control` points sent to the page (every n-th record beyond that).
    #[arg(long, default_value_t = 50_000)]
    pub max_points: usize,
}

/// The fields of a `/control` record the page draws.
#[derive(Deserialize)]
struct ControlIn {
    t_s: f64,
    gamma: f64,
    setpoint: f64,
    drive_v: f64,
    latency_s: f64,
}

/// The page's data: the run's `/control` series (decimated to `max_points`), every event
/// and the trigger times.
fn load(args: &ViewArgs) -> Result<serde_json::Value> {
    let files = resolve_files(&args.files)?;
    let filter = Filter {
        topics: Some(vec![
            "/control".into(),
            "/events".into(),
            "/triggers".into(),
        ]),
        ..Filter::default()
    };
    let mut control = Vec::new();
    let mut events = Vec::new();
    let mut triggers = Vec::new();
    let mut unreadable = 0u64;
    let mut warnings = Vec::new();
    read_log(&files, &filter, |ev| {
        match ev {
            LogEvent::Warning(w) => {
                eprintln!("shakerd: warning: {w}");
                warnings.push(w.to_string());
            }
            LogEvent::Message(ch, m) => match ch.topic.as_str() {
                "/control" => match serde_json::from_slice::<ControlIn>(&m.data) {
                    Ok(c) => control.push(c),
                    Err(_) => unreadable += 1,
                },
                "/events" => match serde_json::from_slice::<serde_json::Value>(&m.data) {
                    Ok(e) => events.push(e),
                    Err(_) => unreadable += 1,
                },
                _ => match serde_json::from_slice::<serde_json::Value>(&m.data) {
                    Ok(t) => triggers.push(t["acknowledged_s"].clone()),
                    Err(_) => unreadable += 1,
                },
            },
        }
        Ok(())
    })?;
    if unreadable > 0 {
        eprintln!(
            "shakerd: warning: {unreadable} records that are not shakerd's JSON were left out"
        );
    }
    if control.is_empty() {
        bail!("the log has no /control record to show");
    }
    let stride = control.len().div_ceil(args.max_points.max(1));
    let pick =
        |f: fn(&ControlIn) -> f64| -> Vec<f64> { control.iter().step_by(stride).map(f).collect() };
    Ok(serde_json::json!({
        "mode": "log",
        "files": files,
        "records": control.len(),
        "stride": stride,
        "control": {
            "t_s": pick(|c| c.t_s),
            "gamma": pick(|c| c.gamma),
            "setpoint": pick(|c| c.setpoint),
            "drive_v": pick(|c| c.drive_v),
            "latency_s": pick(|c| c.latency_s),
        },
        "events": events,
        "triggers": triggers,
        "unreadable": unreadable,
        "warnings": warnings,
    }))
}

#[derive(Clone)]
struct View {
    data: Arc<serde_json::Value>,
}

async fn log_data(State(v): State<View>) -> Response {
    Json(v.data.as_ref().clone()).into_response()
}

/// Only for a local host name (DNS rebinding).
async fn local_only(
    headers: HeaderMap,
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let host = headers
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .unwrap_or("");
    if matches!(host_name(host), "localhost" | "127.0.0.1" | "[::1]") {
        next.run(request).await
    } else {
        refuse(
            StatusCode::FORBIDDEN,
            "shakerd view answers only for localhost",
        )
    }
}

/// Read the log, serve the page until SIGINT or SIGTERM.
pub fn main(args: &ViewArgs) -> Result<ExitCode> {
    if !args.address.is_loopback() {
        bail!(
            "--address {}: shakerd view serves only on a loopback address (it has no token)",
            args.address
        );
    }
    let data = Arc::new(load(args)?);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the view's runtime")?;
    rt.block_on(async move {
        let addr = SocketAddr::new(args.address, args.port);
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .with_context(|| format!("--port: serving on {addr}"))?;
        let local = listener.local_addr()?;
        let router = Router::new()
            .route("/", get(page))
            .route("/assets/{name}", get(asset))
            .route("/api/log", get(log_data))
            .route(
                "/api/mode",
                get(|| async { Json(serde_json::json!({ "mode": "log" })) }),
            )
            .route_layer(axum::middleware::from_fn(local_only))
            .with_state(View { data });
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .context("installing the SIGTERM handler")?;
        // The URL on stdout, for a person and for scripts.
        {
            use std::io::Write as _;
            let mut out = std::io::stdout();
            let _ = writeln!(out, "http://{local}/").and_then(|()| out.flush());
        }
        let stop = async move {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
        };
        axum::serve(listener, router)
            .with_graceful_shutdown(stop)
            .await
            .context("serving the view")
    })?;
    Ok(ExitCode::SUCCESS)
}
