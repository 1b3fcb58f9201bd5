"""Nortek Vector decoders against the public records of tests/data/nortek (README.md there).

Truth: the ``*.expected.json`` files (every record's offset, size, checksum and decoded
fields, the WHOI must-fail inputs, the values the OOI tests and dolfyn/MHKiT's reference file
assert). Each expected value is compared at the precision it is printed with. Unit changes
are restated here from phins.md §4 (0.1 V, 0.1 m/s, 0.1°, 0.01 °C, g = 9.80665 m/s²), not
taken from the codec.
"""

import json
import math
from datetime import UTC, datetime

import numpy as np
import pytest

from acq.errors import ProtocolError
from acq.nortek.batch import decode_capture
from acq.nortek.codec import checksum, decode, encode
from acq.nortek.framer import NortekFramer
from tests.paths import TEST_DATA

DATA = TEST_DATA / "nortek"
FILES = ["vector_burst_mode01.VEC", "vector_data_imu01_slice.bin", "whoi_vector_records.bin",
         "ooi_vector_records.bin"]
G = 9.80665


def load(name):
    data = (DATA / name).read_bytes()
    expected = json.loads((DATA / (name.rsplit(".", 1)[0] + ".expected.json")).read_text())
    assert len(data) == expected["size_bytes"]
    return data, expected


def frames_of(data):
    framer = NortekFramer()
    frames = framer.feed(data) + framer.flush()
    return frames, framer


def printed_tolerance(x: float) -> float:
    """Half a unit of the last digit ``x`` is printed with (json/repr shortest form)."""
    text = repr(float(x)).lower()
    mantissa, _, exponent = text.partition("e")
    decimals = len(mantissa.partition(".")[2])
    return 0.5 * 10.0 ** (-(decimals - int(exponent or 0)))


def assert_printed(actual, expected, what):
    if isinstance(expected, bool) or isinstance(expected, str) or isinstance(expected, int):
        assert actual == expected, what
    elif isinstance(expected, float):
        tolerance = printed_tolerance(expected) * (1 + 1e-9)
        assert abs(float(actual) - expected) <= tolerance, (what, actual, expected)
    else:  # lists (nested)
        actual = np.asarray(actual).tolist()
        assert len(actual) == len(expected), what
        for i, (a, e) in enumerate(zip(actual, expected, strict=True)):
            assert_printed(a, e, f"{what}[{i}]")


def clock_parts(t_s, iso, raw):
    if math.isnan(t_s):
        return {"iso": iso, "raw_bcd_hex": raw.hex()}
    t = datetime.fromtimestamp(t_s, tz=UTC)
    return {"year": t.year, "month": t.month, "day": t.day, "hour": t.hour, "minute": t.minute,
            "second": t.second, "iso": iso, "raw_bcd_hex": raw.hex()}


def velocity_values(m, frame):
    r = m.raw
    return {"count": m.count, "pressure_raw": r["pressure_msb"] * 65536 + r["pressure_lsw"],
            "pressure_dbar": m.pressure_dbar, "ana_in1": m.ana_in1, "ana_in2": m.ana_in2, "vel_raw": r["vel"],
            "vel_m_s": m.vel_mps, "amp": m.amp_counts, "corr_pct": m.corr_pct}


def system_values(m, frame):
    r = m.raw
    return {"size_words": r["size_words"], "clock": clock_parts(m.clock_s, m.clock_iso, r["clock"]),
            "battery_V": m.battery_v, "sound_speed_m_s": m.sound_speed_mps,
            "heading_deg": math.degrees(m.heading_rad), "pitch_deg": math.degrees(m.pitch_rad),
            "roll_deg": math.degrees(m.roll_rad), "temperature_degC": m.temperature_c, "error": m.error,
            "status": m.status, "ana_in": m.ana_in,
            "raw": {k: r[k] for k in ("battery", "sound_speed", "heading", "pitch", "roll", "temperature")}}


def header_values(m, frame):
    return {"size_words": m.raw["size_words"], "clock": clock_parts(m.clock_s, m.clock_iso, m.raw["clock"]),
            "n_records": m.n_records, "noise": m.noise_amp_counts, "corr": m.noise_corr_pct}


def hardware_values(m, frame):
    keys = ("serial_number", "prolog_id", "prolog_fw", "board_config", "pic_version", "hardware_rev",
            "recorder_size_bytes", "status", "vel_range", "firmware_version")
    return {"size_words": m.raw["size_words"], "board_freq_kHz": m.board_freq_khz,
            **{k: m.fields[k] for k in keys}}


def head_values(m, frame):
    return {"size_words": m.raw["size_words"], "head_config": m.head_config,
            "pressure_sensor": m.pressure_sensor, "compass": m.compass, "tilt_sensor": m.tilt_sensor,
            "frequency_kHz": m.frequency_khz,
            "head_type": m.head_type, "head_serial": m.head_serial,
            "beam2inst_matrix_raw": m.raw["beam2inst"].reshape(-1), "beam2inst_matrix": m.beam2inst_matrix,
            "n_beams": m.n_beams, "tilt_sensor_mounting_bit3": m.tilt_sensor_mount}


def user_values(m, frame):
    f, r = m.fields, m.raw
    same = ("n_pings", "avg_interval", "n_beams", "timing_ctrl_reg", "power_ctrl_reg", "compass_update_rate",
            "n_bins", "bin_length", "measurement_interval", "deployment_name", "wrap_mode", "mode",
            "salinity_ppt", "comments", "n_burst_samples", "software_version", "diagnostics_interval",
            "n_samples_diag", "n_beams_cells_diag", "n_pings_diag_wave", "mode_test", "analog_input_address",
            "wave_measurement_mode", "dyn_percent_position", "wave_transmit_pulse", "wave_blank_dist",
            "wave_cell_size", "n_diag_per_wave", "analog_output_scale", "correlation_threshold",
            "transmit_pulse_lag2", "qual_constants")
    return {
        **{k: f[k] for k in same},
        "T1_transmit_pulse_counts": f["t1_transmit_pulse"], "T2_blank_counts": f["t2_blank"],
        "T3_receive_counts": f["t3_receive"], "T4_time_between_pings": f["t4_time_between_pings"],
        "T5_time_between_bursts": f["t5_time_between_bursts"], "fs_Hz": f["fs_hz"],
        "coord_system": r["coord_system"], "coord_system_name": f["coord_system"].upper(),
        "clock_deploy_raw_hex": r["clock_deploy"].hex(), "vel_scale_mm_per_count": f["vel_scale_mm"],
        "software_version_raw": f["software_version_number"],
        "sound_speed_adjust_factor": f["sound_speed_adjust"],
        "timing_ctrl_bits": {
            "profile_continuous_bit1": int(f["profile_mode"] == "continuous"),
            "burst_continuous_bit2": int(f["sampling_mode"] == "continuous"),
            "power_level_bits5_6": f["power_level"], "sync_out_end_bit7": int(f["sync_out"] == "end"),
            "sample_on_sync_bit8": int(f["sample_on_sync"]), "start_on_sync_bit9": int(f["start_on_sync"])},
        "mode_bits": {
            "user_sound_speed_bit0": int(f["user_sound_speed"]),
            "diag_or_wave_bit1": int(f["diag_wave_mode"]), "analog_output_bit2": int(f["analog_output"]),
            "output_format_bit3": int(f["output_format"] == "adv"),
            "velocity_scaling_0p1mm_bit4": int(f["vel_scale_mm"] == 0.1),
            "serial_output_bit5": int(f["serial_output"]), "stage_bit7": int(f["stage"]),
            "analog_power_output_bit8": int(f["analog_power_output"])},
        "clock_deploy": clock_parts(f["clock_deploy_s"], f["clock_deploy_iso"], r["clock_deploy"]),
    }


def probe_values(m, frame):
    out = {"size_words": m.raw["size_words"], "samples": m.samples, "first_sample": m.first_sample}
    for beam in range(3):
        amp = m.amp_counts[beam]
        b = beam + 1
        out.update({f"amp{b}": amp, f"amp{b}_first5": amp[:5], f"amp{b}_sum": int(amp.sum())})
    return out


def imu_values(m, frame):
    stored = frame.raw[82:84]
    return {"size_words": m.raw["size_words"], "ensemble_count": m.ensemble_count, "ahrs_id": m.ahrs_id,
            "ahrs_id_hex": f"0x{m.ahrs_id:02x}", "accel_g_ms_frame": m.raw["accel"],
            "angrt_rad_s_ms_frame": m.gyro_radps, "mag_gauss_ms_frame": m.mag_gauss,
            "orientmat_ms_rows": m.orientation_matrix, "timer_le_u32": m.ticks,
            "ahrs_checksum_bytes_hex": stored.hex(),
            "ahrs_checksum_le": f"0x{int.from_bytes(stored, 'little'):04X}",
            "ahrs_checksum_ok": m.ahrs_checksum_ok}


VALUES = {"velocity_data": velocity_values, "system_data": system_values,
          "velocity_data_header": header_values, "hardware_configuration": hardware_values,
          "head_configuration": head_values,
          "user_configuration": user_values, "probe_check_data": probe_values, "imu_data": imu_values}
TYPES = {"velocity_data": "velocity", "system_data": "system", "velocity_data_header": "velocity_header",
         "hardware_configuration": "hardware_config", "head_configuration": "head_config",
         "user_configuration": "user_config", "probe_check_data": "probe_check", "imu_data": "imu"}


def assert_decoded(values, expected, where):
    for key, value in expected.items():
        assert key in values, f"{where}: no decoded value for {key}"
        if isinstance(value, dict):
            assert_decoded(values[key], value, f"{where}.{key}")
        else:
            assert_printed(values[key], value, f"{where}.{key}")


@pytest.fixture(scope="module", params=FILES)
def vector(request):
    data, expected = load(request.param)
    return request.param, data, expected, *frames_of(data)


def test_framer_finds_every_record_at_its_offset(vector):
    name, data, expected, frames, framer = vector
    assert [f.offset for f in frames] == [r["offset"] for r in expected["records"]]
    assert [len(f.raw) for f in frames] == [r["size"] for r in expected["records"]]
    assert [f.message.type for f in frames] == [TYPES[r["kind"]] for r in expected["records"]]
    for f, r in zip(frames, expected["records"], strict=True):
        assert f.raw == data[f.offset:f.offset + len(f.raw)]
        assert r["checksum_ok"]
        assert f"0x{checksum(f.raw[:-2]):04X}" == r["checksum_stored"] == r["checksum_computed"]
    gaps = sum(g["length"] for g in expected.get("gaps", []))
    assert framer.stats.skipped_bytes == gaps
    assert framer.stats.bytes_in == sum(len(f.raw) for f in frames) + gaps + framer.buffered


def test_every_decoded_value_at_printed_precision(vector):
    name, data, expected, frames, _ = vector
    for f, r in zip(frames, expected["records"], strict=True):
        # the JSON's velocities assume 1 mm/s per count (README: the OOI samples are not from the
        # instrument whose configuration precedes them), i.e. the codec's default context
        m = decode(f.raw) if r["kind"] == "velocity_data" else f.message
        assert_decoded(VALUES[r["kind"]](m, f), r["decoded"], f"{name}@{r['offset']}")


def test_records_reencode_to_their_bytes(vector):
    _, _, _, frames, _ = vector
    for f in frames:
        assert encode(f.message) == f.raw
        assert decode(f.raw) == decode(encode(decode(f.raw)))


def test_si_units_restated_from_the_reference():
    """Closed forms of phins.md §4 on the WHOI system record and the first IMU record."""
    data, _ = load("whoi_vector_records.bin")
    system = decode(data[48:76])
    assert system.battery_v == pytest.approx(147 * 0.1)
    assert system.sound_speed_mps == pytest.approx(15000 * 0.1)
    assert system.heading_rad == pytest.approx(math.radians(299.8))
    assert system.temperature_c == pytest.approx(23.55)
    assert system.clock_iso == "2002-01-03T01:29:02"
    imu = frames_of(load("vector_data_imu01_slice.bin")[0])[0][2].message
    assert np.allclose(imu.accel_mps2, np.asarray(imu.raw["accel"]) * G, rtol=0, atol=1e-15)
    assert imu.device_time_s == pytest.approx(imu.ticks / 62_500)


def test_ooi_user_config_scales_the_velocity_after_it():
    """The OOI user configuration sets Mode bit 4 (0.1 mm/s): the framer applies it to the next record."""
    data, expected = load("ooi_vector_records.bin")
    frames, framer = frames_of(data)
    vel = next(f.message for f in frames if f.message.type == "velocity")
    assert vel.vel_scale_mm == 0.1 and vel.coord_system == "xyz"
    assert np.allclose(vel.vel_mps, np.array([-4023, -2239, 803]) * 1e-4, rtol=0, atol=1e-15)
    assert framer.context.vel_scale_mm == 0.1


def test_ooi_particle_values():
    """What the OOI driver tests assert (raw counts and identifiers)."""
    data, expected = load("ooi_vector_records.bin")
    frames, _ = frames_of(data)
    m = {f.message.type: f.message for f in frames}
    hw, head, user = m["hardware_config"], m["head_config"], m["user_config"]
    assert (hw.raw["serial_number"] + hw.raw["prolog_id"].to_bytes(1).decode() + hw.raw["spare1"].decode()
            + hw.raw["prolog_fw"]) == "VEC 8181      "
    identity = (hw.board_freq_khz, hw.pic_version, hw.hardware_rev, hw.raw["recorder_size"],
                hw.firmware_version)
    assert identity == (65535, 0, 4, 144, "3.36")
    assert (head.pressure_sensor, head.compass, head.tilt_sensor, head.frequency_khz, head.head_type,
            head.head_serial, head.n_beams) == (True, True, True, 6000, 1, "VEC 4943", 3)
    system_block = head.raw["system1"] + head.raw["beam2inst"].astype("<i2").tobytes() + head.raw["system2"]
    assert system_block == data[48 + 22:48 + 198]  # "the 176 bytes at record offset 22..197"
    asserted = expected["records"][2]["upstream_asserted"]["values"]
    deploy = user.raw["clock_deploy"].hex(" ").split()
    assert deploy == [f"{v:02d}" for v in asserted["deploy_start_time"]]
    assert (user.avg_interval, user.raw["coord_system"], user.measurement_interval, user.n_burst_samples,
            user.comments, user.software_version_number, user.sound_speed_adjust) == (
        asserted["avg_interval"], asserted["coordinate_system"], asserted["measurement_interval"],
        asserted["num_sample_per_burst"], asserted["file_comments"], asserted["sw_ver"],
        asserted["sound_speed_adjust"])
    vel = decode(frames[3].raw)
    values = expected["records"][3]["upstream_asserted"]["values"]
    assert vel.raw["vel"].tolist() == [values[f"velocity_beam{i}"] for i in (1, 2, 3)]
    assert vel.amp_counts.tolist() == [values[f"amplitude_beam{i}"] for i in (1, 2, 3)]
    assert vel.corr_pct.tolist() == [values[f"correlation_beam{i}"] for i in (1, 2, 3)]
    assert vel.raw["pressure_msb"] * 65536 + vel.raw["pressure_lsw"] == values["pressure"]
    system = m["system"]
    values = expected["records"][5]["upstream_asserted"]["values"]
    assert system.clock_iso.replace("T", " ") == values["timestamp"]
    assert [system.raw[k] for k in ("battery", "sound_speed", "heading", "pitch", "roll", "temperature")] == [
        values[k] for k in ("battery", "sound_speed", "heading", "pitch", "roll", "temperature")]
    header = m["velocity_header"]
    values = expected["records"][4]["upstream_asserted"]["values"]
    assert header.clock_iso.replace("T", " ") == values["timestamp"] and header.n_records == 880


def test_mhkit_reference_values_of_the_burst_file():
    """dolfyn/MHKiT's reference NetCDF (README): velocity, amplitude, correlation, pressure, system values."""
    data, expected = load("vector_burst_mode01.VEC")
    frames, _ = frames_of(data)
    ref = expected["upstream_asserted"]["variables"]
    vel = [f.message for f in frames if f.message.type == "velocity"]
    assert len(vel) == expected["upstream_asserted"]["n_ensembles"] == 90
    f32 = float(np.finfo(np.float32).eps)
    assert np.allclose(np.array([m.vel_mps for m in vel]).T, ref["vel"]["values"], rtol=2 * f32, atol=0)
    assert np.array_equal(np.array([m.amp_counts for m in vel]).T, ref["amp"]["values"])
    assert np.array_equal(np.array([m.corr_pct for m in vel]).T, ref["corr"]["values"])
    assert np.array_equal([m.pressure_dbar for m in vel], ref["pressure"]["values"])
    # system values sit at the index of the next velocity record (README)
    index = {r["offset"]: r.get("ensemble_index") for r in expected["records"]}
    for f in frames:
        if f.message.type != "system":
            continue
        i, s = index[f.offset], f.message
        for key, value in (("batt", s.battery_v), ("c_sound", s.sound_speed_mps),
                           ("heading", math.degrees(s.heading_rad)), ("pitch", math.degrees(s.pitch_rad)),
                           ("roll", math.degrees(s.roll_rad)), ("temp", s.temperature_c),
                           ("status", s.status), ("error", s.error)):
            assert value == pytest.approx(ref[key]["values"][i], rel=4 * f32, abs=1e-6), (key, i)
    attrs = expected["upstream_asserted"]["attributes"]
    cfg = {f.message.type: f.message for f in frames if f.message.type.endswith("config")}
    hw, head, user = cfg["hardware_config"], cfg["head_config"], cfg["user_config"]
    yes = {True: "yes", False: "no"}
    assert (hw.serial_number, hw.firmware_version, hw.prolog_fw, hw.pic_version, hw.hardware_rev,
            hw.recorder_size_bytes, hw.vel_range) == (
        attrs["serial_number"], attrs["firmware_version"], attrs["ProLogFWver"], attrs["PIC_version"],
        attrs["hardware_rev"], attrs["recorder_size_bytes"], attrs["vel_range"])
    assert (yes[head.pressure_sensor], yes[head.compass], yes[head.tilt_sensor], head.frequency_khz) == (
        attrs["pressure_sensor"], attrs["compass"], attrs["tilt_sensor"], attrs["carrier_freq_kHz"])
    assert np.allclose(head.beam2inst_matrix, ref["beam2inst_orientmat"]["values"], rtol=0, atol=1e-7)
    assert (user.fs_hz, user.n_burst_samples, user.measurement_interval, user.software_version,
            user.deployment_name, user.salinity_ppt, user.comments, user.n_beams, user.n_bins,
            user.compass_update_rate, user.sampling_mode, user.profile_mode, user.power_level + 1,
            user.sync_out, str(user.sample_on_sync), str(user.start_on_sync), str(bool(user.wrap_mode)),
            user.analog_input_address, str(user.user_sound_speed), str(user.analog_output),
            str(user.serial_output), str(user.analog_power_output)) == (
        attrs["fs"], attrs["n_burst"], attrs["duty_cycle_interval"], attrs["software_version"],
        attrs["deployment_name"], attrs["salinity"], attrs["comments"], attrs["n_beams"], attrs["n_bins"],
        attrs["compass_update_rate"], attrs["burst_mode"], attrs["profile_mode"], attrs["power_level"],
        attrs["sync_out_pos"], attrs["sample_on_sync"], attrs["start_on_sync"], attrs["wrap_mode"],
        attrs["analog_in"], attrs["user_specified_sound_speed"], attrs["analog_output"],
        attrs["serial_output"], attrs["power_output_analog"])
    assert {"inst": "xyz"}[attrs["coord_sys"]] == user.coord_system and vel[0].coord_system == "xyz"


def test_whoi_must_fail_inputs_are_rejected():
    _, expected = load("whoi_vector_records.bin")
    for case in expected["must_fail"]:
        raw = bytes.fromhex(case["hex"])
        with pytest.raises(ProtocolError):
            decode(raw)
        frames, framer = frames_of(raw)
        assert frames == [], case["upstream_case"]
        assert framer.stats.skipped_bytes == len(raw)


def test_batch_equals_framer_on_the_vectors(vector):
    name, data, _, frames, framer = vector
    cap = decode_capture(data)
    assert cap.stats == framer.stats
    by_type = {}
    for f in frames:
        by_type.setdefault(f.message.type, []).append(f)
    for table, kind in ((cap.velocity, "velocity"), (cap.system, "system"), (cap.imu, "imu")):
        rows = by_type.get(kind, [])
        assert table["offset"].tolist() == [f.offset for f in rows]
        for row, f in zip(table, rows, strict=True):
            for key, value in f.message.fields.items():
                if key == "ahrs_checksum_ok":
                    value = {True: 1, False: 0, None: -1}[value]
                assert np.array_equal(row[key], value), (name, kind, key)
    assert [f.offset for f in cap.frames] == [f.offset for f in frames
                                              if f.message.type not in ("velocity", "system", "imu")]
