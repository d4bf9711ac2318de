//! What the control thread hands to the recorder, and how each kind is encoded in the log.
//!
//! | topic | encoding | schema | one message per |
//! |---|---|---|---|
//! | `/samples` | protobuf | `shakerd.SampleBatch` ([`SAMPLE_BATCH_PROTO`]) | batch of up to `recorder.frames_per_message` frames |
//! | `/control` | json | jsonschema of [`CycleState`] | drive cycle |
//! | `/events` | json | jsonschema of [`Event`] | supervisor or operator event |
//! | `/triggers` | json | jsonschema of [`TriggerRecord`] | acknowledged camera trigger |
//! | `/truth` | json | jsonschema of [`TruthRecord`] | drive cycle (simulated runs only) |
//!
//! Raw samples are protobuf because it is the one compact binary encoding that Foxglove,
//! the Python `mcap` tools (`mcap-protobuf-support`) and any protobuf library decode from the
//! schema stored in the file alone: packed `float` arrays cost 4 bytes a sample plus a few
//! bytes a batch. The encoder and the schema's `FileDescriptorSet` are written out by hand
//! below (a dozen fields do not justify a code generator).

use serde::Serialize;

/// A batch of raw frames, deinterleaved, as recorded on `/samples`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SamplesRecord {
    /// Device sample index of the first frame.
    pub first_index: u64,
    /// Sample period, in s.
    pub dt_s: f64,
    /// Host receive time of the source batch that completed this record, in ns since the
    /// Unix epoch.
    pub host_time_ns: u64,
    /// Frames lost in the source just before this batch.
    pub lost_before: u64,
    /// Acceleration channel, in V.
    pub accel: Vec<f32>,
    /// Phase-reference channel, in V.
    pub reference: Vec<f32>,
}

/// Controller state at the end of one drive cycle (`/control`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, schemars::JsonSchema)]
#[schemars(title = "shakerd.CycleState")]
pub struct CycleState {
    /// Device time of the end of the cycle, in s.
    pub t_s: f64,
    /// Cycle number.
    pub cycle: u64,
    /// Γ measured over this cycle.
    pub gamma: f64,
    /// Γ setpoint in force.
    pub setpoint: f64,
    /// setpoint − Γ.
    pub error: f64,
    /// Drive amplitude applied after this cycle, in V peak.
    pub drive_v: f64,
    /// What the PID asked for at its last update, in V peak.
    pub pid_output_v: f64,
    /// Proportional term, in V.
    pub p: f64,
    /// Integral term, in V.
    pub i: f64,
    /// Derivative term, in V.
    pub d: f64,
    /// Whether the PID ran on this cycle.
    pub pid_update: bool,
    /// PID mode: `"manual"` or `"automatic"`; `"open_loop"` in the running phase of an
    /// open-loop run.
    pub mode: &'static str,
    /// Limit that bound the drive: `"none"`, `"min"`, `"max"` or `"slew"`.
    pub limited: &'static str,
    /// Supervisor phase.
    pub phase: &'static str,
    /// Measured drive frequency, in Hz.
    pub frequency_hz: f64,
    /// Phase of the acceleration against the reference, in rad.
    pub phase_rad: f64,
    /// Fundamental acceleration amplitude, in V.
    pub amplitude_v: f64,
    /// Acceleration peak-to-peak, in V.
    pub accel_pp_v: f64,
    /// Samples between the closing sample of this cycle and the end of its batch, times
    /// the sample period, plus the wall time from the batch's arrival to the drive command,
    /// in s (0 when no command was sent).
    pub latency_s: f64,
}

/// Severity of an [`Event`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
#[schemars(inline)]
pub enum Severity {
    /// Normal operation (phase changes, videos, setpoint changes).
    Info,
    /// Something the operator should look at.
    Warning,
    /// A fault that made the drive safe.
    Fault,
}

/// A supervisor or operator event (`/events`).
#[derive(Debug, Clone, PartialEq, Serialize, schemars::JsonSchema)]
#[schemars(title = "shakerd.Event")]
pub struct Event {
    /// Device time, in s.
    pub t_s: f64,
    /// Machine-readable kind (`soft_start_done`, `abort_gamma`, `sensor_flat`, ...).
    pub kind: &'static str,
    /// Severity.
    pub severity: Severity,
    /// Human-readable reason, with the numbers that caused it.
    pub message: String,
    /// Last measured Γ.
    pub gamma: f64,
    /// Drive amplitude at the time, in V peak.
    pub drive_v: f64,
}

/// One acknowledged camera trigger (`/triggers`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, schemars::JsonSchema)]
#[schemars(title = "shakerd.Trigger")]
pub struct TriggerRecord {
    /// Video number in this run (0-based).
    pub video: u32,
    /// Pulse number in the video (0-based, two per pair).
    pub pulse: u32,
    /// When it was commanded to fire, device clock, in s.
    pub commanded_s: f64,
    /// When the trigger box reported it fired, device clock, in s.
    pub acknowledged_s: f64,
}

/// Ground truth from a simulated plant (`/truth`), one per drive period.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, schemars::JsonSchema)]
#[schemars(title = "shakerd.Truth")]
pub struct TruthRecord {
    /// End of the drive period, device clock, in s.
    pub t_s: f64,
    /// Drive period number.
    pub cycle: u64,
    /// The plant's true Γ over the period.
    pub gamma: f64,
    /// Drive amplitude at the amplifier input, in V peak.
    pub drive_v: f64,
    /// Amplifier internal gain, in V/V.
    pub amplifier_gain: f64,
    /// Mean electrical power from the amplifier, in W.
    pub electrical_power_w: f64,
    /// Mean mechanical power into the grains, in W.
    pub power_into_grains_w: f64,
    /// Horizontal kinetic energy per grain normalised, K_n = K/(m A² ω²).
    pub k_n: f64,
    /// Cell state: `"no-grains"`, `"fluid"` or `"absorbing"`.
    pub state: &'static str,
    /// Whether the cell is in the (quasi-)absorbing state.
    pub absorbing: bool,
    /// Whether the cell holds grains at all.
    pub has_grains: bool,
}

/// Everything the control thread sends to the recorder.
#[derive(Debug, Clone)]
pub enum Record {
    /// A source batch (deinterleaved), regrouped by the recorder.
    Samples(SamplesRecord),
    /// Per-cycle controller state.
    Cycle(CycleState),
    /// An event.
    Event(Event),
    /// A camera trigger.
    Trigger(TriggerRecord),
    /// Plant ground truth.
    Truth(TruthRecord),
}

/// The `.proto` text of the `/samples` schema (documentation; the file stores its
/// compiled `FileDescriptorSet`, [`sample_batch_descriptor`]).
pub const SAMPLE_BATCH_PROTO: &str = r#"syntax = "proto3";
package shakerd;
// A run of consecutive DAQ frames. Frame k was sampled at (first_index + k) * dt_s on the
// device clock; the MCAP log time of the message is first_index * dt_s in ns.
message SampleBatch {
  uint64 first_index = 1;   // device sample index of the first frame
  double dt_s = 2;          // sample period, s
  uint64 host_time_ns = 3;  // host receive time, ns since the Unix epoch
  uint64 lost_before = 4;   // frames lost in the source just before this batch
  repeated float accel = 5; // acceleration channel, V (packed)
  repeated float ref = 6;   // phase-reference channel, V (packed)
}
"#;

/// Protobuf message name of the `/samples` schema.
pub const SAMPLE_BATCH_NAME: &str = "shakerd.SampleBatch";

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn put_key(out: &mut Vec<u8>, field: u32, wire: u8) {
    put_varint(out, (u64::from(field) << 3) | u64::from(wire));
}

fn put_bytes(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_key(out, field, 2);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

fn put_packed_f32(out: &mut Vec<u8>, field: u32, values: &[f32]) {
    if values.is_empty() {
        return;
    }
    put_key(out, field, 2);
    put_varint(out, 4 * values.len() as u64);
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

impl SamplesRecord {
    /// Append the protobuf encoding of this batch to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        put_key(out, 1, 0);
        put_varint(out, self.first_index);
        put_key(out, 2, 1);
        out.extend_from_slice(&self.dt_s.to_le_bytes());
        put_key(out, 3, 0);
        put_varint(out, self.host_time_ns);
        if self.lost_before != 0 {
            put_key(out, 4, 0);
            put_varint(out, self.lost_before);
        }
        put_packed_f32(out, 5, &self.accel);
        put_packed_f32(out, 6, &self.reference);
    }

    /// Decode what [`Self::encode`] wrote (the recorder's own tests and `recover` checks);
    /// `None` on a malformed message.
    pub fn decode(mut buf: &[u8]) -> Option<SamplesRecord> {
        fn varint(buf: &mut &[u8]) -> Option<u64> {
            let mut v = 0u64;
            for shift in (0..64).step_by(7) {
                let (&b, rest) = buf.split_first()?;
                *buf = rest;
                v |= u64::from(b & 0x7f) << shift;
                if b & 0x80 == 0 {
                    return Some(v);
                }
            }
            None
        }
        fn floats(bytes: &[u8]) -> Vec<f32> {
            bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect()
        }
        let mut r = SamplesRecord::default();
        while !buf.is_empty() {
            let key = varint(&mut buf)?;
            match (key >> 3, key & 7) {
                (1, 0) => r.first_index = varint(&mut buf)?,
                (3, 0) => r.host_time_ns = varint(&mut buf)?,
                (4, 0) => r.lost_before = varint(&mut buf)?,
                (2, 1) => {
                    let (b, rest) = buf.split_at_checked(8)?;
                    r.dt_s = f64::from_le_bytes(b.try_into().ok()?);
                    buf = rest;
                }
                (f @ (5 | 6), 2) => {
                    let len = usize::try_from(varint(&mut buf)?).ok()?;
                    let (b, rest) = buf.split_at_checked(len)?;
                    buf = rest;
                    if f == 5 {
                        r.accel = floats(b);
                    } else {
                        r.reference = floats(b);
                    }
                }
                _ => return None,
            }
        }
        Some(r)
    }
}

/// The compiled `FileDescriptorSet` of [`SAMPLE_BATCH_PROTO`], as the MCAP protobuf profile
/// wants it in the schema record.
pub fn sample_batch_descriptor() -> Vec<u8> {
    // FieldDescriptorProto: name = 1, number = 3, label = 4, type = 5, json_name = 10.
    fn field(name: &str, number: u64, repeated: bool, ty: u64) -> Vec<u8> {
        let mut f = Vec::new();
        put_bytes(&mut f, 1, name.as_bytes());
        put_key(&mut f, 3, 0);
        put_varint(&mut f, number);
        put_key(&mut f, 4, 0);
        put_varint(&mut f, if repeated { 3 } else { 1 });
        put_key(&mut f, 5, 0);
        put_varint(&mut f, ty);
        put_bytes(&mut f, 10, name.as_bytes());
        f
    }
    const DOUBLE: u64 = 1;
    const FLOAT: u64 = 2;
    const UINT64: u64 = 4;
    let mut msg = Vec::new();
    put_bytes(&mut msg, 1, b"SampleBatch");
    for f in [
        field("first_index", 1, false, UINT64),
        field("dt_s", 2, false, DOUBLE),
        field("host_time_ns", 3, false, UINT64),
        field("lost_before", 4, false, UINT64),
        field("accel", 5, true, FLOAT),
        field("ref", 6, true, FLOAT),
    ] {
        put_bytes(&mut msg, 2, &f);
    }
    // FileDescriptorProto: name = 1, package = 2, message_type = 4, syntax = 12.
    let mut file = Vec::new();
    put_bytes(&mut file, 1, b"shakerd/sample_batch.proto");
    put_bytes(&mut file, 2, b"shakerd");
    put_bytes(&mut file, 4, &msg);
    put_bytes(&mut file, 12, b"proto3");
    // FileDescriptorSet: file = 1.
    let mut set = Vec::new();
    put_bytes(&mut set, 1, &file);
    set
}

/// The JSON schema of `T` (draft 2020-12), derived from the struct and its doc comments.
fn schema_of<T: schemars::JsonSchema>() -> String {
    serde_json::to_string(&schemars::schema_for!(T)).expect("a schema serialises")
}

/// JSON schema of [`CycleState`].
pub fn cycle_state_schema() -> String {
    schema_of::<CycleState>()
}

/// JSON schema of [`Event`].
pub fn event_schema() -> String {
    schema_of::<Event>()
}

/// JSON schema of [`TriggerRecord`].
pub fn trigger_schema() -> String {
    schema_of::<TriggerRecord>()
}

/// JSON schema of [`TruthRecord`].
pub fn truth_schema() -> String {
    schema_of::<TruthRecord>()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_round_trip() {
        let r = SamplesRecord {
            first_index: 123_456_789,
            dt_s: 5e-5,
            host_time_ns: 1_700_000_000_000_000_000,
            lost_before: 3,
            accel: vec![0.25, -1.5, 3.0],
            reference: vec![1.0, 0.0, -1.0],
        };
        let mut buf = Vec::new();
        r.encode(&mut buf);
        // 3 + 3 floats → 24 bytes of payload plus a small header.
        assert!(buf.len() < 24 + 40, "{}", buf.len());
        assert_eq!(SamplesRecord::decode(&buf), Some(r));
        assert_eq!(SamplesRecord::decode(&buf[..buf.len() - 1]), None);
    }

    #[test]
    fn schemas_are_json_objects_with_all_fields() {
        let cycle = CycleState {
            t_s: 1.0,
            cycle: 1,
            gamma: 2.0,
            setpoint: 2.0,
            error: 0.0,
            drive_v: 1.0,
            pid_output_v: 1.0,
            p: 0.0,
            i: 1.0,
            d: 0.0,
            pid_update: true,
            mode: "automatic",
            limited: "none",
            phase: "running",
            frequency_hz: 70.0,
            phase_rad: 0.0,
            amplitude_v: 0.2,
            accel_pp_v: 0.4,
            latency_s: 0.0,
        };
        conforms(&cycle_state_schema(), "shakerd.CycleState", &cycle);
        let event = Event {
            t_s: 1.0,
            kind: "safe",
            severity: Severity::Fault,
            message: "m".into(),
            gamma: 2.0,
            drive_v: 0.0,
        };
        conforms(&event_schema(), "shakerd.Event", &event);
        let trigger = TriggerRecord {
            video: 0,
            pulse: 1,
            commanded_s: 1.0,
            acknowledged_s: 1.0001,
        };
        conforms(&trigger_schema(), "shakerd.Trigger", &trigger);
        let truth = TruthRecord {
            t_s: 1.0,
            cycle: 70,
            gamma: 2.3,
            drive_v: 1.0,
            amplifier_gain: 10.0,
            electrical_power_w: 3.0,
            power_into_grains_w: 0.1,
            k_n: 0.2,
            state: "fluid",
            absorbing: false,
            has_grains: true,
        };
        conforms(&truth_schema(), "shakerd.Truth", &truth);
    }

    /// The schema is an object schema titled `title` whose properties are exactly the
    /// serialised fields of `record`, each of the JSON type the schema gives it.
    fn conforms<T: serde::Serialize>(schema: &str, title: &str, record: &T) {
        let schema: serde_json::Value = serde_json::from_str(schema).unwrap();
        assert_eq!(schema["type"], "object", "{schema}");
        assert_eq!(schema["title"], title, "{schema}");
        let value = serde_json::to_value(record).unwrap();
        let props = schema["properties"].as_object().unwrap();
        let obj = value.as_object().unwrap();
        let mut a: Vec<_> = props.keys().collect();
        let mut b: Vec<_> = obj.keys().collect();
        a.sort();
        b.sort();
        assert_eq!(a, b, "{title}");
        for (k, v) in obj {
            let ok = match props[k]["type"].as_str() {
                Some("number") => v.is_number(),
                Some("integer") => v.is_u64() || v.is_i64(),
                Some("string") => v.is_string(),
                Some("boolean") => v.is_boolean(),
                // An enum, inline: one of its constants.
                None => props[k]["oneOf"]
                    .as_array()
                    .is_some_and(|alts| alts.iter().any(|a| a["const"] == *v)),
                Some(other) => panic!("{title}.{k}: unexpected type {other}"),
            };
            assert!(ok, "{title}.{k} = {v} against {}", props[k]);
        }
    }
}
