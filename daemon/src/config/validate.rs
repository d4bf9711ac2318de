//! The checks of a configuration: each key's range, then its relations to the keys it
//! depends on, table by table in the file's order; the first refusal is the one reported.

use super::{
    Config, DaqDevice, DevicesConfig, GeneratorDevice, LockInDevice, ReconnectConfig, Step,
    T7Device, TriggerDevice,
};

/// `Err((key, reason))`: the dotted key refused and why.
type Checked = Result<(), (String, String)>;

impl Config {
    /// Check ranges and the relations between keys; `Err((key, reason))`.
    pub fn validate(&self) -> Result<(), (String, String)> {
        run(self)?;
        sensor(self)?;
        control(self)?;
        limits(self)?;
        supervisor(self)?;
        recorder(self)?;
        self.gains()
            .validate()
            .map_err(|e| ("control".to_string(), format!("PID gains refused: {e}")))?;
        plant(self)?;
        if let Some(d) = &self.devices {
            devices(self, d)?;
        }
        camera(self)?;
        live(self)?;
        realtime(self)?;
        protocol(self)
    }
}

/// `v` must be finite and > 0.
fn pos(key: &str, v: f64) -> Checked {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err((key.into(), format!("must be a finite number > 0 (got {v})")))
    }
}

/// `v` must be finite and >= 0.
fn nonneg(key: &str, v: f64) -> Checked {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err((
            key.into(),
            format!("must be a finite number >= 0 (got {v})"),
        ))
    }
}

/// `ok`, or `key` is refused for `reason`.
fn check(ok: bool, key: &str, reason: String) -> Checked {
    if ok {
        Ok(())
    } else {
        Err((key.into(), reason))
    }
}

fn run(c: &Config) -> Checked {
    nonneg("run.duration_s", c.run.duration_s)?;
    Ok(())
}

fn sensor(c: &Config) -> Checked {
    pos(
        "sensor.accel_sensitivity_v_per_g",
        c.sensor.accel_sensitivity_v_per_g,
    )?;
    pos("sensor.drive_frequency_hz", c.sensor.drive_frequency_hz)?;
    pos("sensor.frequency_tolerance", c.sensor.frequency_tolerance)?;
    check(
        c.sensor.frequency_tolerance < 1.0,
        "sensor.frequency_tolerance",
        format!("must be < 1 (got {})", c.sensor.frequency_tolerance),
    )?;
    nonneg(
        "sensor.ref_hysteresis_fraction",
        c.sensor.ref_hysteresis_fraction,
    )?;
    check(
        c.sensor.ref_hysteresis_fraction < 1.0,
        "sensor.ref_hysteresis_fraction",
        format!("must be < 1 (got {})", c.sensor.ref_hysteresis_fraction),
    )?;
    pos("sensor.ref_min_hysteresis_v", c.sensor.ref_min_hysteresis_v)?;
    Ok(())
}

fn control(c: &Config) -> Checked {
    pos("control.setpoint_min", c.control.setpoint_min)?;
    pos("control.setpoint_max", c.control.setpoint_max)?;
    check(
        c.control.setpoint_min <= c.control.setpoint_max,
        "control.setpoint_min",
        format!(
            "must not exceed control.setpoint_max ({} > {})",
            c.control.setpoint_min, c.control.setpoint_max
        ),
    )?;
    check(
        c.control.setpoint >= c.control.setpoint_min
            && c.control.setpoint <= c.control.setpoint_max,
        "control.setpoint",
        format!(
            "must lie in [control.setpoint_min, control.setpoint_max] = [{}, {}] (got {})",
            c.control.setpoint_min, c.control.setpoint_max, c.control.setpoint
        ),
    )?;
    check(
        c.control.cycles_per_update >= 1,
        "control.cycles_per_update",
        "must be at least 1".into(),
    )?;
    pos("control.kp", c.control.kp)?;
    nonneg("control.ti_s", c.control.ti_s)?;
    nonneg("control.td_s", c.control.td_s)?;
    pos("control.tf_s", c.control.tf_s)?;
    check(
        (0.0..=1.0).contains(&c.control.b),
        "control.b",
        format!("must lie in [0, 1] (got {})", c.control.b),
    )?;
    pos("control.tt_s", c.control.tt_s)?;
    pos("control.setpoint_rate_per_s", c.control.setpoint_rate_per_s)?;
    Ok(())
}

fn limits(c: &Config) -> Checked {
    pos("limits.amplitude_max_v", c.limits.amplitude_max_v)?;
    pos("limits.slew_rate_v_per_s", c.limits.slew_rate_v_per_s)?;
    pos("limits.gamma_abort", c.limits.gamma_abort)?;
    check(
        c.control.setpoint_max < c.limits.gamma_abort,
        "control.setpoint_max",
        format!(
            "must be below limits.gamma_abort ({} >= {})",
            c.control.setpoint_max, c.limits.gamma_abort
        ),
    )?;
    pos("limits.accel_peak_max_g", c.limits.accel_peak_max_g)?;
    check(
        c.limits.accel_peak_max_g > c.limits.gamma_abort,
        "limits.accel_peak_max_g",
        format!(
            "must exceed limits.gamma_abort ({} g <= {}): a raw sample's peak is at least \
             the fundamental's amplitude Γ, so a lower limit would abort below the Γ limit",
            c.limits.accel_peak_max_g, c.limits.gamma_abort
        ),
    )?;
    Ok(())
}

fn supervisor(c: &Config) -> Checked {
    let s = &c.supervisor;
    pos("supervisor.initial_amplitude_v", s.initial_amplitude_v)?;
    check(
        s.initial_amplitude_v <= c.limits.amplitude_max_v,
        "supervisor.initial_amplitude_v",
        format!(
            "must not exceed limits.amplitude_max_v ({} > {})",
            s.initial_amplitude_v, c.limits.amplitude_max_v
        ),
    )?;
    pos("supervisor.soft_start_rate_per_s", s.soft_start_rate_per_s)?;
    pos("supervisor.soft_start_timeout_s", s.soft_start_timeout_s)?;
    pos(
        "supervisor.soft_stop_rate_v_per_s",
        s.soft_stop_rate_v_per_s,
    )?;
    check(
        s.soft_stop_rate_v_per_s <= c.limits.slew_rate_v_per_s,
        "supervisor.soft_stop_rate_v_per_s",
        format!(
            "must not exceed limits.slew_rate_v_per_s ({} V/s > {} V/s): a soft stop may \
             not move the drive faster than the drive's slew limit",
            s.soft_stop_rate_v_per_s, c.limits.slew_rate_v_per_s
        ),
    )?;
    pos("supervisor.sensor_timeout_s", s.sensor_timeout_s)?;
    pos("supervisor.reference_timeout_s", s.reference_timeout_s)?;
    nonneg("supervisor.flat_accel_v", s.flat_accel_v)?;
    check(
        s.flat_cycles >= 1,
        "supervisor.flat_cycles",
        "must be at least 1".into(),
    )?;
    pos("supervisor.gamma_implausible", s.gamma_implausible)?;
    check(
        s.gamma_implausible > c.limits.gamma_abort,
        "supervisor.gamma_implausible",
        format!(
            "must exceed limits.gamma_abort ({} <= {})",
            s.gamma_implausible, c.limits.gamma_abort
        ),
    )?;
    nonneg(
        "supervisor.min_drive_for_checks_v",
        s.min_drive_for_checks_v,
    )?;
    check(
        s.open_loop_fraction > 0.0 && s.open_loop_fraction < 1.0,
        "supervisor.open_loop_fraction",
        format!("must lie in (0, 1) (got {})", s.open_loop_fraction),
    )?;
    pos("supervisor.open_loop_time_s", s.open_loop_time_s)?;
    pos("supervisor.watchdog_timeout_s", s.watchdog_timeout_s)?;
    Ok(())
}

fn recorder(c: &Config) -> Checked {
    let r = &c.recorder;
    check(
        r.chunk_size_bytes >= 1024,
        "recorder.chunk_size_bytes",
        format!("must be at least 1024 (got {})", r.chunk_size_bytes),
    )?;
    check(
        (1..=19).contains(&r.zstd_level),
        "recorder.zstd_level",
        format!("must lie in 1..=19 (got {})", r.zstd_level),
    )?;
    pos("recorder.flush_interval_s", r.flush_interval_s)?;
    check(
        r.rotate_size_bytes >= r.chunk_size_bytes,
        "recorder.rotate_size_bytes",
        format!(
            "must be at least recorder.chunk_size_bytes ({} < {})",
            r.rotate_size_bytes, r.chunk_size_bytes
        ),
    )?;
    nonneg("recorder.rotate_duration_s", r.rotate_duration_s)?;
    nonneg("recorder.data_rate_mb_per_hour", r.data_rate_mb_per_hour)?;
    nonneg("recorder.disk_reserve_mb", r.disk_reserve_mb)?;
    check(
        r.ring_capacity >= 64,
        "recorder.ring_capacity",
        format!("must be at least 64 (got {})", r.ring_capacity),
    )?;
    check(
        r.frames_per_message >= 1,
        "recorder.frames_per_message",
        "must be at least 1".into(),
    )?;
    Ok(())
}

/// Without the simulated plant built in, `[plant]` is `cellsim serve`'s to check.
#[cfg(not(feature = "sim"))]
fn plant(_: &Config) -> Checked {
    Ok(())
}

#[cfg(feature = "sim")]
fn plant(c: &Config) -> Checked {
    if let Some(p) = &c.plant {
        use sim_plant::plant::PlantError;
        if let Err(e) = p.validate() {
            return Err(match e {
                PlantError::Config { field, reason } => (format!("plant.{field}"), reason),
                other => ("plant".into(), other.to_string()),
            });
        }
    }
    Ok(())
}

fn devices(c: &Config, d: &DevicesConfig) -> Checked {
    generator(c, &d.generator)?;
    const SOURCES: &str = "[devices.daq] (raw samples), [devices.t7] (a LabJack T7's raw \
                           samples) or [devices.lockin] (the lock-in's amplitude)";
    let given = [d.daq.is_some(), d.t7.is_some(), d.lockin.is_some()];
    if given.iter().filter(|&&g| g).count() > 1 {
        let key = if d.lockin.is_some() {
            "devices.lockin"
        } else {
            "devices.t7"
        };
        return Err((
            key.into(),
            format!("give one Γ source, {SOURCES}, not both"),
        ));
    }
    if let Some(q) = &d.daq {
        daq(c, q)?;
        match &d.trigger {
            Some(t) => trigger(t)?,
            None => {
                return Err((
                    "devices.trigger".into(),
                    "is required with [devices.daq] (the camera trigger box)".into(),
                ))
            }
        }
    } else if let Some(t) = &d.t7 {
        t7(c, t)?;
        check(
            d.trigger.is_none(),
            "devices.trigger",
            "the trigger box counts ticks of the DAQ's sample clock and is reset by the DAQ's \
             START; a T7 exports neither (its scan clock is internal), so the box's ticks \
             would not be its scans: remove [devices.trigger] with [devices.t7]"
                .into(),
        )?;
        check(
            c.protocol.video.is_empty() || t.trigger_fio.is_some(),
            "protocol.video",
            "videos on [devices.t7] need its camera trigger line: set devices.t7.trigger_fio \
             (the FIO line wired to the camera's trigger input)"
                .into(),
        )?;
    } else if let Some(l) = &d.lockin {
        lockin(c, l)?;
        check(
            d.trigger.is_none(),
            "devices.trigger",
            "the trigger box counts ticks of the DAQ's sample clock: with \
             [devices.lockin] there is no DAQ, so no clock to arm it on; remove \
             [devices.trigger]"
                .into(),
        )?;
        check(
            c.protocol.video.is_empty(),
            "protocol.video",
            "videos need the camera trigger box, which needs [devices.daq]'s clock; a \
             run on [devices.lockin] has neither"
                .into(),
        )?;
    } else {
        return Err(("devices".into(), format!("needs a Γ source: {SOURCES}")));
    }
    reconnect(&d.reconnect)
}

fn t7(c: &Config, t: &T7Device) -> Checked {
    let s = &c.supervisor;
    t.endpoints()?;
    pos("devices.t7.scan_rate_hz", t.scan_rate_hz)?;
    check(
        t.scan_rate_hz > 4.0 * c.sensor.drive_frequency_hz,
        "devices.t7.scan_rate_hz",
        format!(
            "must exceed 4 × sensor.drive_frequency_hz ({} <= {})",
            t.scan_rate_hz,
            4.0 * c.sensor.drive_frequency_hz
        ),
    )?;
    // The driver's set-up as the run will make it: its scan list, columns and limits.
    let driver = t.to_driver(&c.camera);
    let entries = driver.scan_entries();
    check(
        entries as f64 * t.scan_rate_hz <= drivers::t7::MAX_SAMPLE_RATE_HZ,
        "devices.t7.scan_rate_hz",
        format!(
            "{entries} scan-list entries (2 inputs{}) × {} Hz is over the T7's {} samples/s",
            if t.trigger_fio.is_some() {
                ", the trigger's stream-out and its read-back"
            } else {
                ""
            },
            t.scan_rate_hz,
            drivers::t7::MAX_SAMPLE_RATE_HZ
        ),
    )?;
    if let Some(fio) = t.trigger_fio {
        trigger_line(c, t, fio)?;
    }
    for (key, ain) in [
        ("devices.t7.accel_ain", t.accel_ain),
        ("devices.t7.reference_ain", t.reference_ain),
    ] {
        check(
            ain <= drivers::t7::MAX_AIN,
            key,
            format!(
                "AIN{ain} is not a built-in analog input (0 … {})",
                drivers::t7::MAX_AIN
            ),
        )?;
    }
    check(
        t.accel_ain != t.reference_ain,
        "devices.t7.reference_ain",
        format!(
            "AIN{} is the accelerometer's input too (devices.t7.accel_ain)",
            t.reference_ain
        ),
    )?;
    for (key, range) in [
        ("devices.t7.accel_range_v", t.accel_range_v),
        ("devices.t7.reference_range_v", t.reference_range_v),
    ] {
        check(
            drivers::t7::gain_index(range).is_some(),
            key,
            format!("must be 10, 1, 0.1 or 0.01 (± V; got {range})"),
        )?;
    }
    let full_scale_g = t.accel_range_v / c.sensor.accel_sensitivity_v_per_g;
    check(
        full_scale_g > c.limits.accel_peak_max_g,
        "devices.t7.accel_range_v",
        format!(
            "±{} V is ±{full_scale_g} g at sensor.accel_sensitivity_v_per_g = {} V/g, not above \
             limits.accel_peak_max_g = {} g: the input would clip before the peak check fires",
            t.accel_range_v, c.sensor.accel_sensitivity_v_per_g, c.limits.accel_peak_max_g
        ),
    )?;
    let columns = driver.columns() as u16;
    check(
        t.samples_per_packet == 0
            || (t.samples_per_packet.is_multiple_of(columns)
                && usize::from(t.samples_per_packet) <= drivers::t7::packet::MAX_SAMPLES),
        "devices.t7.samples_per_packet",
        format!(
            "must be 0 (the largest) or a multiple of {columns} (whole scans of the 2 \
             inputs{}) up to {} (got {})",
            if t.trigger_fio.is_some() {
                " and the trigger line"
            } else {
                ""
            },
            drivers::t7::packet::MAX_SAMPLES,
            t.samples_per_packet
        ),
    )?;
    nonneg("devices.t7.settling_us", t.settling_us)?;
    check(
        t.resolution_index <= 8,
        "devices.t7.resolution_index",
        format!("must be 0 … 8 (got {})", t.resolution_index),
    )?;
    pos("devices.t7.reply_timeout_s", t.reply_timeout_s)?;
    pos("devices.t7.data_timeout_s", t.data_timeout_s)?;
    check(
        t.data_timeout_s > t.packet_time_s(),
        "devices.t7.data_timeout_s",
        format!(
            "{} s is not above the time of one stream packet, {:.4} s ({} samples at {} Hz × \
             {columns} per scan): every packet would come too late",
            t.data_timeout_s,
            t.packet_time_s(),
            driver.effective_samples_per_packet(),
            t.scan_rate_hz
        ),
    )?;
    check(
        t.data_timeout_s < s.sensor_timeout_s,
        "devices.t7.data_timeout_s",
        format!(
            "must be below supervisor.sensor_timeout_s ({} s >= {} s): the driver's \
             silence detector must fire before the supervisor's, so the loss is \
             reported with the driver's reason",
            t.data_timeout_s, s.sensor_timeout_s
        ),
    )?;
    if let Some(why) = driver.problem() {
        return Err(("devices.t7".into(), why));
    }
    Ok(())
}

/// The camera trigger on FIO `fio` of the T7: the line, the pulse, and a pattern that fits
/// the stream-out buffer.
fn trigger_line(c: &Config, t: &T7Device, fio: u8) -> Checked {
    let k = &c.camera;
    check(
        fio <= drivers::t7::trigger::MAX_FIO,
        "devices.t7.trigger_fio",
        format!("FIO{fio} is not a line of the T7 (FIO0 … FIO7)"),
    )?;
    pos("devices.t7.trigger_pulse_s", t.trigger_pulse_s)?;
    let pulse = t.trigger_pulse_scans();
    let spacing = (k.pair_spacing_s * t.scan_rate_hz).round();
    check(
        f64::from(pulse) < spacing,
        "devices.t7.trigger_pulse_s",
        format!(
            "{} s is {pulse} scans at {} Hz, not shorter than camera.pair_spacing_s ({} s, \
             {spacing} scans): the two pulses of a pair would merge",
            t.trigger_pulse_s, t.scan_rate_hz, k.pair_spacing_s
        ),
    )?;
    let period = (k.period_s * t.scan_rate_hz).round();
    check(
        spacing + f64::from(pulse) < period,
        "camera.pair_spacing_s",
        format!(
            "{} s ({spacing} scans) plus a pulse of {pulse} scans is not shorter than \
             camera.period_s ({} s, {period} scans at {} Hz): the second pulse would run into \
             the next pair",
            k.pair_spacing_s, k.period_s, t.scan_rate_hz
        ),
    )?;
    let scans = t.trigger_pattern_scans(k);
    check(
        drivers::t7::T7TriggerConfig::buffer_for(scans).is_some(),
        "camera.period_s",
        format!(
            "{} s (and camera.lead_s {} s) is {scans} scans at devices.t7.scan_rate_hz {} Hz: \
             one period of the pattern needs a stream-out buffer of twice {} bytes, more \
             than the {} bytes the driver uses",
            k.period_s,
            k.lead_s,
            t.scan_rate_hz,
            2 * scans,
            drivers::t7::trigger::MAX_BUFFER_BYTES
        ),
    )
}

fn lockin(c: &Config, l: &LockInDevice) -> Checked {
    let s = &c.supervisor;
    check(
        !l.path.as_os_str().is_empty(),
        "devices.lockin.path",
        "is required".into(),
    )?;
    check(l.baud > 0, "devices.lockin.baud", "must be > 0".into())?;
    pos("devices.lockin.time_constant_s", l.time_constant_s)?;
    pos("devices.lockin.sensitivity_v", l.sensitivity_v)?;
    check(
        [6, 12, 18, 24].contains(&l.filter_slope_db_per_octave),
        "devices.lockin.filter_slope_db_per_octave",
        format!(
            "must be 6, 12, 18 or 24 (got {})",
            l.filter_slope_db_per_octave
        ),
    )?;
    pos("devices.lockin.reply_timeout_s", l.reply_timeout_s)?;
    pos("devices.lockin.reading_interval_s", l.reading_interval_s)?;
    let model = l.to_driver().model;
    check(
        model.time_constant_index(l.time_constant_s).is_some(),
        "devices.lockin.time_constant_s",
        format!(
            "{} s is not one of the {model}'s time constants: {:?}",
            l.time_constant_s,
            model.time_constants_s()
        ),
    )?;
    check(
        model.sensitivity_index(l.sensitivity_v).is_some(),
        "devices.lockin.sensitivity_v",
        format!(
            "{} V is not one of the {model}'s sensitivities: {:?}",
            l.sensitivity_v,
            model.sensitivities_v()
        ),
    )?;
    // R is rms: Γ = setpoint_max reads R = Γ·S/√2.
    let r_max =
        c.control.setpoint_max * c.sensor.accel_sensitivity_v_per_g / std::f64::consts::SQRT_2;
    check(
        r_max < l.sensitivity_v,
        "devices.lockin.sensitivity_v",
        format!(
            "full scale {} V rms is not above the R of the highest setpoint, {r_max:.4} V \
             rms (control.setpoint_max = {} × sensor.accel_sensitivity_v_per_g = {} V/g / \
             √2): every run near it would overload",
            l.sensitivity_v, c.control.setpoint_max, c.sensor.accel_sensitivity_v_per_g
        ),
    )?;
    check(
        l.reading_interval_s > l.line_time_s(),
        "devices.lockin.reading_interval_s",
        format!(
            "{} s is shorter than a reading's line time at {} baud, {:.4} s (≈ {} bytes \
             at 10 bits a byte)",
            l.reading_interval_s,
            l.baud,
            l.line_time_s(),
            super::LOCKIN_BYTES_PER_READING
        ),
    )?;
    check(
        l.reading_interval_s < s.reference_timeout_s,
        "devices.lockin.reading_interval_s",
        format!(
            "must be below supervisor.reference_timeout_s ({} s >= {} s): the supervisor \
             would find no valid Γ between two readings",
            l.reading_interval_s, s.reference_timeout_s
        ),
    )?;
    check(
        l.reading_interval_s + l.reply_timeout_s < s.sensor_timeout_s,
        "devices.lockin.reply_timeout_s",
        format!(
            "reading_interval_s + reply_timeout_s ({} s + {} s) must be below \
             supervisor.sensor_timeout_s ({} s): the driver's timeout must fire before the \
             supervisor's, so the loss is reported with the driver's reason",
            l.reading_interval_s, l.reply_timeout_s, s.sensor_timeout_s
        ),
    )?;
    Ok(())
}

fn generator(c: &Config, g: &GeneratorDevice) -> Checked {
    let s = &c.supervisor;
    match (&g.path, &g.tcp) {
        (Some(_), Some(_)) | (None, None) => {
            return Err((
                "devices.generator".into(),
                "give exactly one of `path` (serial port) and `tcp` (host:port)".into(),
            ))
        }
        (None, Some(addr)) => {
            check(
                addr.parse::<std::net::SocketAddr>().is_ok(),
                "devices.generator.tcp",
                format!("must be an address like \"192.168.1.20:5025\" (got {addr:?})"),
            )?;
        }
        (Some(_), None) => {}
    }
    check(g.baud > 0, "devices.generator.baud", "must be > 0".into())?;
    nonneg("devices.generator.min_amplitude_v", g.min_amplitude_v)?;
    nonneg(
        "devices.generator.min_update_interval_s",
        g.min_update_interval_s,
    )?;
    pos("devices.generator.reply_timeout_s", g.reply_timeout_s)?;
    check(
        g.safe_wait_s() < s.watchdog_timeout_s,
        "devices.generator.reply_timeout_s",
        format!(
            "the make-safe wait it implies, 3 × devices.generator.reply_timeout_s + \
             0.2 s with reply_timeout_s = {} s, must be below \
             supervisor.watchdog_timeout_s ({} s >= {} s): a make-safe wait longer \
             than the watchdog, which gets no heartbeat meanwhile, trips it; raise \
             supervisor.watchdog_timeout_s or lower the reply timeout",
            g.reply_timeout_s,
            g.safe_wait_s(),
            s.watchdog_timeout_s
        ),
    )?;
    check(
        s.initial_amplitude_v >= g.min_amplitude_v,
        "supervisor.initial_amplitude_v",
        format!(
            "must be at least devices.generator.min_amplitude_v ({} V < {} V): the \
             generator cannot output less, a smaller command switches its output off",
            s.initial_amplitude_v, g.min_amplitude_v
        ),
    )?;
    Ok(())
}

fn daq(c: &Config, q: &DaqDevice) -> Checked {
    let s = &c.supervisor;
    check(
        !q.path.as_os_str().is_empty(),
        "devices.daq.path",
        "is required".into(),
    )?;
    check(q.baud > 0, "devices.daq.baud", "must be > 0".into())?;
    pos("devices.daq.sample_rate_hz", q.sample_rate_hz)?;
    check(
        q.sample_rate_hz > 4.0 * c.sensor.drive_frequency_hz,
        "devices.daq.sample_rate_hz",
        format!(
            "must exceed 4 × sensor.drive_frequency_hz ({} <= {})",
            q.sample_rate_hz,
            4.0 * c.sensor.drive_frequency_hz
        ),
    )?;
    pos("devices.daq.range_v", q.range_v)?;
    check(
        q.block_frames >= 1,
        "devices.daq.block_frames",
        "must be at least 1".into(),
    )?;
    pos("devices.daq.reply_timeout_s", q.reply_timeout_s)?;
    pos("devices.daq.data_timeout_s", q.data_timeout_s)?;
    check(
        q.data_timeout_s < s.sensor_timeout_s,
        "devices.daq.data_timeout_s",
        format!(
            "must be below supervisor.sensor_timeout_s ({} s >= {} s): the driver's \
             silence detector must fire before the supervisor's, so the loss is \
             reported with the driver's reason",
            q.data_timeout_s, s.sensor_timeout_s
        ),
    )?;
    Ok(())
}

fn trigger(t: &TriggerDevice) -> Checked {
    check(
        !t.path.as_os_str().is_empty(),
        "devices.trigger.path",
        "is required".into(),
    )?;
    check(t.baud > 0, "devices.trigger.baud", "must be > 0".into())?;
    pos("devices.trigger.reply_timeout_s", t.reply_timeout_s)?;
    Ok(())
}

fn reconnect(r: &ReconnectConfig) -> Checked {
    pos("devices.reconnect.initial_backoff_s", r.initial_backoff_s)?;
    check(
        r.backoff_factor.is_finite() && r.backoff_factor >= 1.0,
        "devices.reconnect.backoff_factor",
        format!("must be a finite number >= 1 (got {})", r.backoff_factor),
    )?;
    pos("devices.reconnect.max_backoff_s", r.max_backoff_s)?;
    check(
        r.max_backoff_s >= r.initial_backoff_s,
        "devices.reconnect.max_backoff_s",
        format!(
            "must be at least devices.reconnect.initial_backoff_s ({} < {})",
            r.max_backoff_s, r.initial_backoff_s
        ),
    )?;
    pos("devices.reconnect.give_up_after_s", r.give_up_after_s)?;
    Ok(())
}

fn camera(c: &Config) -> Checked {
    let k = &c.camera;
    pos("camera.pair_spacing_s", k.pair_spacing_s)?;
    pos("camera.period_s", k.period_s)?;
    check(
        k.pair_spacing_s < k.period_s,
        "camera.pair_spacing_s",
        format!(
            "must be smaller than camera.period_s ({} >= {})",
            k.pair_spacing_s, k.period_s
        ),
    )?;
    pos("camera.max_video_s", k.max_video_s)?;
    nonneg("camera.lead_s", k.lead_s)?;
    Ok(())
}

fn live(c: &Config) -> Checked {
    let l = &c.live;
    if let Some(t) = &l.token {
        check(
            t.chars().count() >= 16 && !t.chars().any(char::is_whitespace),
            "live.token",
            "must be at least 16 characters, without spaces".to_string(),
        )?;
        check(
            l.token_file.is_none(),
            "live.token_file",
            "give the token once: live.token or live.token_file, not both".to_string(),
        )?;
    }
    check(
        l.address.is_loopback() || l.token.is_some() || l.token_file.is_some(),
        "live.address",
        format!(
            "{} is not a loopback address: serving the live view there needs live.token or \
             live.token_file",
            l.address
        ),
    )?;
    check(
        l.foxglove_port == 0 || l.foxglove_port != l.http_port,
        "live.http_port",
        format!("must differ from live.foxglove_port (both {})", l.http_port),
    )?;
    check(
        l.dashboard_rate_hz.is_finite()
            && l.dashboard_rate_hz > 0.0
            && l.dashboard_rate_hz <= 1000.0,
        "live.dashboard_rate_hz",
        format!("must lie in (0, 1000] Hz (got {})", l.dashboard_rate_hz),
    )
}

fn realtime(c: &Config) -> Checked {
    let p = c.realtime.priority;
    check(
        (1..=99).contains(&p),
        "realtime.priority",
        format!("must lie in 1..=99, the SCHED_FIFO priorities (got {p})"),
    )
}

fn protocol(c: &Config) -> Checked {
    let k = &c.camera;
    let in_bounds = |key: String, g: f64| -> Checked {
        check(
            g.is_finite() && g >= c.control.setpoint_min && g <= c.control.setpoint_max,
            &key,
            format!(
                "must lie in [control.setpoint_min, control.setpoint_max] = [{}, {}] (got {g})",
                c.control.setpoint_min, c.control.setpoint_max
            ),
        )
    };
    for (i, step) in c.protocol.step.iter().enumerate() {
        let key = |k: &str| format!("protocol.step[{i}].{k}");
        match *step {
            Step::Hold { gamma, duration_s } | Step::Ramp { gamma, duration_s } => {
                in_bounds(key("gamma"), gamma)?;
                pos(&key("duration_s"), duration_s)?;
            }
            Step::SettleThenJump {
                settle_gamma,
                settle_s,
                gamma,
                duration_s,
            } => {
                in_bounds(key("settle_gamma"), settle_gamma)?;
                pos(&key("settle_s"), settle_s)?;
                in_bounds(key("gamma"), gamma)?;
                pos(&key("duration_s"), duration_s)?;
            }
        }
    }
    for (i, v) in c.protocol.video.iter().enumerate() {
        nonneg(&format!("protocol.video[{i}].start_s"), v.start_s)?;
        pos(&format!("protocol.video[{i}].duration_s"), v.duration_s)?;
        check(
            v.duration_s <= k.max_video_s,
            &format!("protocol.video[{i}].duration_s"),
            format!(
                "exceeds the camera's memory, camera.max_video_s ({} > {})",
                v.duration_s, k.max_video_s
            ),
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use crate::config::tests::{refused, DEVICES};
    use crate::config::{Config, EMBEDDED_DEFAULT};

    #[test]
    fn out_of_range_names_key_and_reason() {
        let e = Config::parse("[control]\nsetpoint = 3.5\n", "c.toml").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("c.toml: key `control.setpoint`"), "{msg}");
        assert!(msg.contains("3.5"), "{msg}");

        let e = Config::parse("[limits]\ngamma_abort = 2.0\n", "d.toml").unwrap_err();
        assert!(e.to_string().contains("control.setpoint_max"), "{e}");
    }

    #[test]
    fn generator_needs_exactly_one_transport() {
        let both = DEVICES.replace(
            "path = \"/dev/ttyUSB0\"",
            "path = \"/dev/ttyUSB0\"\ntcp = \"127.0.0.1:5025\"",
        );
        let e = Config::parse(&both, "g.toml").unwrap_err();
        assert!(e.to_string().contains("devices.generator"), "{e}");
        let tcp = DEVICES.replace("path = \"/dev/ttyUSB0\"", "tcp = \"127.0.0.1:5025\"");
        assert!(Config::parse(&tcp, "g.toml").is_ok());
        let bad = DEVICES.replace("path = \"/dev/ttyUSB0\"", "tcp = \"localhost\"");
        let e = Config::parse(&bad, "g.toml").unwrap_err();
        assert!(e.to_string().contains("devices.generator.tcp"), "{e}");
    }

    #[test]
    fn devices_need_their_paths_and_known_keys() {
        let e =
            Config::parse(&DEVICES.replace("path = \"/dev/ttyACM0\"", ""), "p.toml").unwrap_err();
        assert!(e.to_string().contains("devices.daq.path"), "{e}");
        let e = Config::parse(
            &DEVICES.replace("[devices.trigger]", "[devices.trigger]\nbaudrate = 9600"),
            "p.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("baudrate"), "{e}");
        let e = Config::parse(
            &DEVICES.replace(
                "[devices.generator]",
                "[devices.generator]\nload_setting = \"75-ohm\"",
            ),
            "p.toml",
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("load_setting") || e.to_string().contains("75-ohm"),
            "{e}"
        );
    }

    #[test]
    fn make_safe_wait_must_be_shorter_than_the_watchdog() {
        // 3 × 0.5 s + 0.2 s = 1.7 s against the default 1 s watchdog.
        let (key, reason) = refused(&DEVICES.replace("watchdog_timeout_s = 2.0", ""));
        assert_eq!(key, "devices.generator.reply_timeout_s", "{reason}");
        assert!(reason.contains("supervisor.watchdog_timeout_s"), "{reason}");
        assert!(reason.contains("(1.7 s >= 1 s)"), "{reason}");
        assert!(reason.contains("reply_timeout_s = 0.5 s"), "{reason}");
        // 3 × 0.25 s + 0.2 s = 0.95 s < 1 s.
        let short = DEVICES.replace("watchdog_timeout_s = 2.0", "").replace(
            "[devices.generator]",
            "[devices.generator]\nreply_timeout_s = 0.25",
        );
        assert!(Config::parse(&short, "x.toml").is_ok());
        // Without instruments there is no make-safe wait: a short watchdog is fine.
        let plant = format!("{EMBEDDED_DEFAULT}\n[supervisor]\nwatchdog_timeout_s = 0.02\n");
        assert!(Config::parse(&plant, "x.toml").is_ok());
    }

    #[test]
    fn daq_silence_must_be_detected_before_the_supervisors() {
        let text = DEVICES.replace(
            "watchdog_timeout_s = 2.0",
            "watchdog_timeout_s = 2.0\nsensor_timeout_s = 0.3",
        );
        let (key, reason) = refused(&text);
        assert_eq!(key, "devices.daq.data_timeout_s", "{reason}");
        assert!(reason.contains("supervisor.sensor_timeout_s"), "{reason}");
        assert!(reason.contains("(0.3 s >= 0.3 s)"), "{reason}");
        let ok = text.replace("[devices.daq]", "[devices.daq]\ndata_timeout_s = 0.25");
        assert!(Config::parse(&ok, "x.toml").is_ok());
        let plant = format!("{EMBEDDED_DEFAULT}\n[supervisor]\nsensor_timeout_s = 0.3\n");
        assert!(Config::parse(&plant, "x.toml").is_ok());
    }

    #[test]
    fn initial_amplitude_must_be_one_the_generator_can_output() {
        let text = DEVICES.replace(
            "watchdog_timeout_s = 2.0",
            "watchdog_timeout_s = 2.0\ninitial_amplitude_v = 0.001",
        );
        let (key, reason) = refused(&text);
        assert_eq!(key, "supervisor.initial_amplitude_v", "{reason}");
        assert!(
            reason.contains("devices.generator.min_amplitude_v"),
            "{reason}"
        );
        assert!(reason.contains("(0.001 V < 0.005 V)"), "{reason}");
        let at_min = text.replace("initial_amplitude_v = 0.001", "initial_amplitude_v = 0.005");
        assert!(Config::parse(&at_min, "x.toml").is_ok());
        let plant = format!("{EMBEDDED_DEFAULT}\n[supervisor]\ninitial_amplitude_v = 0.001\n");
        assert!(Config::parse(&plant, "x.toml").is_ok());
    }

    #[test]
    fn soft_stop_must_not_be_faster_than_the_slew_limit() {
        let (key, reason) = refused("[supervisor]\nsoft_stop_rate_v_per_s = 50.0\n");
        assert_eq!(key, "supervisor.soft_stop_rate_v_per_s", "{reason}");
        assert!(reason.contains("limits.slew_rate_v_per_s"), "{reason}");
        assert!(reason.contains("(50 V/s > 5 V/s)"), "{reason}");
        let equal = "[supervisor]\nsoft_stop_rate_v_per_s = 5.0\n";
        assert!(Config::parse(equal, "x.toml").is_ok());
        let both =
            "[supervisor]\nsoft_stop_rate_v_per_s = 50.0\n[limits]\nslew_rate_v_per_s = 50.0\n";
        assert!(Config::parse(both, "x.toml").is_ok());
    }

    #[test]
    fn new_keys_are_range_checked() {
        for (text, key) in [
            (
                "[supervisor]\nsoft_start_timeout_s = 0\n",
                "supervisor.soft_start_timeout_s",
            ),
            (
                "[supervisor]\nsoft_start_timeout_s = inf\n",
                "supervisor.soft_start_timeout_s",
            ),
            (
                "[limits]\naccel_peak_max_g = -1\n",
                "limits.accel_peak_max_g",
            ),
            (
                "[limits]\naccel_peak_max_g = nan\n",
                "limits.accel_peak_max_g",
            ),
            (
                "[control]\nsetpoint_rate_per_s = 0\n",
                "control.setpoint_rate_per_s",
            ),
            (
                "[control]\nsetpoint_rate_per_s = -0.5\n",
                "control.setpoint_rate_per_s",
            ),
        ] {
            let (k, reason) = refused(text);
            assert_eq!(k, key, "{text}: {reason}");
        }
        let e = Config::parse("[recorder]\nfsync = 1\n", "x.toml").unwrap_err();
        assert!(e.to_string().contains("fsync"), "{e}");
    }

    #[test]
    fn accel_peak_limit_must_exceed_the_gamma_limit() {
        let (key, reason) = refused("[limits]\naccel_peak_max_g = 3.5\n");
        assert_eq!(key, "limits.accel_peak_max_g", "{reason}");
        assert!(reason.contains("limits.gamma_abort"), "{reason}");
        assert!(reason.contains("(3.5 g <= 4)"), "{reason}");
        let (key, _) = refused("[limits]\naccel_peak_max_g = 4.0\n");
        assert_eq!(key, "limits.accel_peak_max_g");
        assert!(Config::parse("[limits]\naccel_peak_max_g = 4.01\n", "x.toml").is_ok());
    }

    #[test]
    fn the_live_view_off_loopback_needs_a_token() {
        let (key, reason) = refused("[live]\nenabled = true\naddress = \"0.0.0.0\"\n");
        assert_eq!(key, "live.address", "{reason}");
        assert!(reason.contains("live.token"), "{reason}");
        let token = "[live]\naddress = \"0.0.0.0\"\ntoken = \"0123456789abcdef0123\"\n";
        assert!(Config::parse(token, "x.toml").is_ok());
        assert!(Config::parse("[live]\naddress = \"::1\"\n", "x.toml").is_ok());
        let (key, _) = refused("[live]\ntoken = \"short\"\n");
        assert_eq!(key, "live.token");
        let (key, _) = refused(
            "[live]\ntoken = \"0123456789abcdef0123\"\ntoken_file = \"/etc/shakerd/token\"\n",
        );
        assert_eq!(key, "live.token_file");
        let (key, _) = refused("[live]\nfoxglove_port = 9000\nhttp_port = 9000\n");
        assert_eq!(key, "live.http_port");
        let (key, _) = refused("[live]\ndashboard_rate_hz = 0\n");
        assert_eq!(key, "live.dashboard_rate_hz");
        let e = Config::parse("[live]\naddress = \"localhost:80\"\n", "x.toml").unwrap_err();
        assert!(e.to_string().contains("address"), "{e}");
    }

    #[test]
    fn the_realtime_priority_is_a_sched_fifo_one() {
        let c = Config::parse("", "x.toml").unwrap();
        assert!(!c.realtime.enabled);
        assert_eq!(c.realtime.priority, 40);
        assert!(c.realtime.lock_memory);
        for bad in [0, 100] {
            let e = Config::parse(
                &format!("[realtime]\nenabled = true\npriority = {bad}\n"),
                "rt.toml",
            )
            .unwrap_err()
            .to_string();
            assert!(e.starts_with("rt.toml: key `realtime.priority`"), "{e}");
            assert!(
                e.contains("1..=99") && e.contains(&format!("got {bad}")),
                "{e}"
            );
        }
        let e = Config::parse("[realtime]\npriority = -1\n", "rt.toml").unwrap_err();
        assert!(e.to_string().contains("priority"), "{e}");
        let e = Config::parse("[realtime]\nenable = true\n", "rt.toml").unwrap_err();
        assert!(e.to_string().contains("enable"), "{e}");
        let c = Config::parse(
            "[realtime]\nenabled = true\npriority = 99\nlock_memory = false\n",
            "x.toml",
        )
        .unwrap();
        assert!(c.realtime.enabled && !c.realtime.lock_memory);
        assert_eq!(c.realtime.priority, 99);
    }

    /// The generator and the lock-in as the Γ source, the rest defaults.
    const LOCKIN: &str = r#"
[supervisor]
watchdog_timeout_s = 2.0
[devices.generator]
path = "/dev/ttyUSB0"
[devices.lockin]
path = "/dev/ttyUSB1"
"#;

    #[test]
    fn the_lockin_is_one_gamma_source_checked_key_by_key() {
        let c = Config::parse(LOCKIN, "l.toml").unwrap();
        let l = c.devices.unwrap().lockin.unwrap();
        assert_eq!(l.baud, 19200);
        assert_eq!(l.reading_interval_s, 0.05);
        // Both sources, or neither.
        let both = format!("{DEVICES}\n[devices.lockin]\npath = \"/dev/ttyUSB1\"\n");
        let (key, reason) = refused(&both);
        assert_eq!(key, "devices.lockin", "{reason}");
        assert!(reason.contains("not both"), "{reason}");
        let (key, reason) =
            refused(&LOCKIN.replace("[devices.lockin]\npath = \"/dev/ttyUSB1\"", ""));
        assert_eq!(key, "devices", "{reason}");
        assert!(reason.contains("Γ source"), "{reason}");
        // The DAQ still needs its trigger box; the lock-in refuses one, and videos.
        let (key, _) = refused(&DEVICES.replace("[devices.trigger]\npath = \"/dev/ttyACM1\"", ""));
        assert_eq!(key, "devices.trigger");
        let (key, reason) = refused(&format!(
            "{LOCKIN}[devices.trigger]\npath = \"/dev/ttyACM1\"\n"
        ));
        assert_eq!(key, "devices.trigger", "{reason}");
        assert!(reason.contains("DAQ's sample clock"), "{reason}");
        let (key, _) = refused(&format!(
            "{LOCKIN}[[protocol.video]]\nstart_s = 1.0\nduration_s = 1.0\n"
        ));
        assert_eq!(key, "protocol.video");
        // Settings the model lacks, and relations to the other keys.
        for (extra, key, says) in [
            (
                "time_constant_s = 0.02",
                "devices.lockin.time_constant_s",
                "SR830",
            ),
            (
                "sensitivity_v = 0.3",
                "devices.lockin.sensitivity_v",
                "SR830",
            ),
            (
                "sensitivity_v = 0.2",
                "devices.lockin.sensitivity_v",
                "setpoint_max",
            ),
            (
                "filter_slope_db_per_octave = 30",
                "devices.lockin.filter_slope_db_per_octave",
                "24",
            ),
            (
                "reading_interval_s = 0.01",
                "devices.lockin.reading_interval_s",
                "19200 baud",
            ),
            (
                "reading_interval_s = 0.3",
                "devices.lockin.reading_interval_s",
                "reference_timeout_s",
            ),
            (
                "reply_timeout_s = 0.5",
                "devices.lockin.reply_timeout_s",
                "sensor_timeout_s",
            ),
            ("model = \"sr850\"", "model", "sr830"),
        ] {
            let text = LOCKIN.replace("/dev/ttyUSB1\"", &format!("/dev/ttyUSB1\"\n{extra}"));
            let e = Config::parse(&text, "l.toml").unwrap_err().to_string();
            assert!(e.contains(key) && e.contains(says), "{extra}: {e}");
        }
        // An SR860 has 20 mV and 0.3 s too; the 1-2-5 steps are the same.
        let sr860 = LOCKIN.replace(
            "/dev/ttyUSB1\"",
            "/dev/ttyUSB1\"\nmodel = \"sr860\"\nbaud = 115200\nreading_interval_s = 0.02",
        );
        assert!(Config::parse(&sr860, "l.toml").is_ok());
    }

    /// The generator and a T7 on loopback as the Γ source, the rest defaults.
    const T7: &str = r#"
[supervisor]
watchdog_timeout_s = 2.0
[devices.generator]
path = "/dev/ttyUSB0"
[devices.t7]
command_addr = "127.0.0.1:5502"
stream_addr = "127.0.0.1:5702"
"#;

    #[test]
    fn the_t7_is_a_third_gamma_source_checked_key_by_key() {
        let c = Config::parse(T7, "t.toml").unwrap();
        let t = c.devices.unwrap().t7.unwrap();
        assert_eq!((t.accel_ain, t.reference_ain), (0, 1));
        let e = t.endpoints().unwrap();
        assert_eq!(e.stream.port(), 5702);
        let lan = T7.replace(
            "command_addr = \"127.0.0.1:5502\"\nstream_addr = \"127.0.0.1:5702\"",
            "address = \"192.168.1.207\"",
        );
        let t = Config::parse(&lan, "t.toml")
            .unwrap()
            .devices
            .unwrap()
            .t7
            .unwrap();
        let e = t.endpoints().unwrap();
        assert_eq!((e.command.port(), e.stream.port()), (502, 702));
        // One source only; no trigger box and no videos with it.
        let (key, reason) = refused(&format!(
            "{DEVICES}\n{}",
            &T7[T7.find("[devices.t7]").unwrap()..]
        ));
        assert_eq!(key, "devices.t7", "{reason}");
        assert!(reason.contains("not both"), "{reason}");
        let (key, reason) = refused(&format!("{T7}[devices.trigger]\npath = \"/dev/ttyACM1\"\n"));
        assert_eq!(key, "devices.trigger", "{reason}");
        assert!(reason.contains("T7 exports neither"), "{reason}");
        let video = "[[protocol.video]]\nstart_s = 1.0\nduration_s = 1.0\n";
        let (key, reason) = refused(&format!("{T7}{video}"));
        assert_eq!(key, "protocol.video");
        assert!(reason.contains("trigger_fio"), "{reason}");
        // Videos with the T7's own trigger line; a period the stream-out buffer cannot hold
        // refused (at 25 kHz, 0.2 s is 5000 scans: twice 10 kB).
        let fio = T7.replace("5702\"", "5702\"\ntrigger_fio = 3");
        let c = Config::parse(&format!("{fio}{video}"), "t.toml").unwrap();
        let t = c.devices.unwrap().t7.unwrap();
        let d = t.to_driver(&c.camera).trigger.unwrap();
        assert_eq!(
            (d.fio, d.pulse_scans, d.buffer_bytes),
            (3, 2, 16384),
            "{d:?}"
        );
        let (key, reason) = refused(&format!(
            "{}[camera]\nperiod_s = 0.5\n{video}",
            fio.replace("5702\"", "5702\"\nscan_rate_hz = 25000")
        ));
        assert_eq!(key, "camera.period_s", "{reason}");
        assert!(reason.contains("stream-out buffer"), "{reason}");
        // Key by key.
        for (extra, key, says) in [
            ("address = \"10.0.0.2\"", "devices.t7.address", "not both"),
            (
                "scan_rate_hz = 200",
                "devices.t7.scan_rate_hz",
                "4 × sensor.drive_frequency_hz",
            ),
            ("scan_rate_hz = 60000", "devices.t7.scan_rate_hz", "100000"),
            ("accel_ain = 14", "devices.t7.accel_ain", "AIN14"),
            ("reference_ain = 0", "devices.t7.reference_ain", "accel_ain"),
            (
                "reference_range_v = 5",
                "devices.t7.reference_range_v",
                "10, 1, 0.1 or 0.01",
            ),
            (
                "accel_range_v = 1",
                "devices.t7.accel_range_v",
                "accel_peak_max_g",
            ),
            (
                "samples_per_packet = 513",
                "devices.t7.samples_per_packet",
                "multiple of 2",
            ),
            (
                "samples_per_packet = 3",
                "devices.t7.samples_per_packet",
                "multiple of 2",
            ),
            (
                "trigger_fio = 0\nsamples_per_packet = 4",
                "devices.t7.samples_per_packet",
                "multiple of 3 (whole scans of the 2 inputs and the trigger line)",
            ),
            ("trigger_fio = 8", "devices.t7.trigger_fio", "FIO8"),
            (
                "trigger_fio = 0\n[camera]\npair_spacing_s = 0.1999",
                "camera.pair_spacing_s",
                "next pair",
            ),
            (
                "trigger_fio = 0\ntrigger_pulse_s = 0.004",
                "devices.t7.trigger_pulse_s",
                "pair_spacing_s",
            ),
            (
                "trigger_fio = 0\nscan_rate_hz = 40000",
                "devices.t7.scan_rate_hz",
                "trigger's stream-out",
            ),
            ("settling_us = -1", "devices.t7.settling_us", ">= 0"),
            (
                "resolution_index = 9",
                "devices.t7.resolution_index",
                "0 … 8",
            ),
            ("reply_timeout_s = 0", "devices.t7.reply_timeout_s", "> 0"),
            (
                "data_timeout_s = 0.6",
                "devices.t7.data_timeout_s",
                "sensor_timeout_s",
            ),
            (
                "data_timeout_s = 0.02",
                "devices.t7.data_timeout_s",
                "stream packet",
            ),
            ("ain = 2", "ain", "unknown field"),
        ] {
            let text = T7.replace("5702\"", &format!("5702\"\n{extra}"));
            let e = Config::parse(&text, "t.toml").unwrap_err().to_string();
            assert!(
                e.contains("t.toml") && e.contains(key) && e.contains(says),
                "{extra}: {e}"
            );
        }
        for (from, to, key, says) in [
            (
                "127.0.0.1:5502",
                "127.0.0.1",
                "devices.t7.command_addr",
                "IP address and port",
            ),
            (
                "127.0.0.1:5702",
                "127.0.0.1:0",
                "devices.t7.stream_addr",
                "port 0",
            ),
            (
                "stream_addr = \"127.0.0.1:5702\"",
                "",
                "devices.t7.stream_addr",
                "required",
            ),
        ] {
            let e = Config::parse(&T7.replace(from, to), "t.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains(key) && e.contains(says), "{to}: {e}");
        }
        let e = Config::parse(&lan.replace("192.168.1.207", "t7.lab"), "t.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("devices.t7.address") && e.contains("not an IP address"),
            "{e}"
        );
        let (key, _) = refused(&T7.replace(
            "command_addr = \"127.0.0.1:5502\"\nstream_addr = \"127.0.0.1:5702\"",
            "",
        ));
        assert_eq!(key, "devices.t7.address");
    }
}
