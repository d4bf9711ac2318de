//! The JSON-lines output of `shakerd replay`: one line per message, payloads decoded.

use std::io::Write;

use serde::Serialize;

use super::{LogChannel, LogMessage};
use crate::record::records::{SamplesRecord, SAMPLE_BATCH_NAME};

#[derive(Serialize)]
struct SamplesJson<'a> {
    first_index: u64,
    dt_s: f64,
    host_time_ns: u64,
    lost_before: u64,
    accel: &'a [f32],
    #[serde(rename = "ref")]
    reference: &'a [f32],
}

/// Write one message as a JSON line: `{"topic", "log_time", "publish_time", "sequence",
/// "message"}` (log and publish time in ns); JSON payloads verbatim, `/samples` batches
/// decoded to numbers (`first_index`, `dt_s`, `host_time_ns`, `lost_before`, `accel`, `ref`);
/// a payload that does not decode gives `"message": null` and an `"error"`.
///
/// # Errors
/// The writer's.
pub fn write_json_line(
    out: &mut impl Write,
    channel: &LogChannel,
    msg: &LogMessage,
) -> std::io::Result<()> {
    out.write_all(b"{\"topic\":")?;
    serde_json::to_writer(&mut *out, &channel.topic)?;
    write!(
        out,
        ",\"log_time\":{},\"publish_time\":{},\"sequence\":{},\"message\":",
        msg.log_time, msg.publish_time, msg.sequence
    )?;
    let mut error: Option<String> = None;
    if channel.message_encoding == "json" {
        match serde_json::from_slice::<serde::de::IgnoredAny>(&msg.data) {
            Ok(_) => out.write_all(msg.data.trim_ascii())?,
            Err(e) => {
                out.write_all(b"null")?;
                error = Some(format!("invalid JSON payload: {e}"));
            }
        }
    } else if channel.message_encoding == "protobuf" && channel.schema_name == SAMPLE_BATCH_NAME {
        match SamplesRecord::decode(&msg.data) {
            Ok(r) => serde_json::to_writer(
                &mut *out,
                &SamplesJson {
                    first_index: r.first_index,
                    dt_s: r.dt_s,
                    host_time_ns: r.host_time_ns,
                    lost_before: r.lost_before,
                    accel: &r.accel,
                    reference: &r.reference,
                },
            )?,
            Err(e) => {
                out.write_all(b"null")?;
                error = Some(format!(
                    "{} payload of {} bytes does not decode: {e}",
                    SAMPLE_BATCH_NAME,
                    msg.data.len()
                ));
            }
        }
    } else {
        out.write_all(b"null")?;
        error = Some(format!(
            "no decoder for encoding {:?} with schema {:?} ({} bytes)",
            channel.message_encoding,
            channel.schema_name,
            msg.data.len()
        ));
    }
    if let Some(e) = error {
        out.write_all(b",\"error\":")?;
        serde_json::to_writer(&mut *out, &e)?;
    }
    out.write_all(b"}\n")
}
