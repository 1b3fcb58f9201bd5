"""PHINS Std Bin emulator → framer → polecal values, vs the NavSamples truth and phins.md conventions."""

import calendar
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from acq.errors import DeviceError
from acq.phins.stdbin_emulator import DEFAULT_BLOCKS, EARTH_RATE_RADPS, PhinsStdbinEmulator
from acq.phins.stdbin_framer import StdbinFramer
from acq.samples import NavSamples

ALL_NAV = ["attitude_heading", "heading_roll_pitch_rate", "rotation_rate_vessel_frame",
           "acceleration_vessel_frame", "position", "speed_geographic_frame", "system_date",
           "ins_user_status", "speed_vessel_frame",
           "acceleration_geographic_frame", "course_speed_over_ground", "attitude_quaternion",
           "raw_acceleration_vessel_frame", "raw_rotation_rate_vessel_frame", "attitude_heading_deviation",
           "gnss1"]


def samples(n=40, dt=0.05, seed=0) -> NavSamples:
    rng = np.random.default_rng(seed)
    t = 100.0 + np.arange(n) * dt
    return NavSamples(
        t_s=t, utc_s=calendar.timegm((2024, 2, 29, 23, 59, 58)) + (t - t[0]),
        roll_rad=rng.uniform(-0.6, 0.6, n), pitch_rad=rng.uniform(-0.6, 0.6, n),
        heading_rad=rng.uniform(-math.pi, 2 * math.pi, n), rates_b_radps=rng.normal(0, 0.3, (n, 3)),
        vel_ned_mps=rng.normal(0, 1.5, (n, 3)), accel_b_mps2=rng.normal(0, 2, (n, 3)) + [0, 0, -9.8],
        lat_deg=rng.uniform(-70, 70, n), lon_deg=rng.uniform(-180, 180, n), depth_m=rng.uniform(0, 3000, n))


def run(emulator, now_s):
    framer = StdbinFramer()
    frames = framer.feed(emulator.poll(now_s))
    assert framer.stats.skipped_bytes == framer.stats.bad_checksums == 0
    return [f.message for f in frames]


@pytest.mark.parametrize("version", [2, 3, 4, 5])
def test_round_trip_to_polecal_fields(version):
    s = samples()
    blocks = [b for b in ALL_NAV if version >= 3 or b != "raw_rotation_rate_vessel_frame"]
    emulator = PhinsStdbinEmulator(s, rate_hz=20.0, version=version, blocks=blocks, baud=921600)
    messages = run(emulator, now_s=1e9)
    assert len(messages) == len(s)
    R = Rotation.from_euler("ZYX", np.stack([s.heading_rad, s.pitch_rad, s.roll_rad], axis=-1))
    for i, m in enumerate(messages):
        assert m.version == version and m.counter == i
        assert m.heading_rad == pytest.approx(s.heading_rad[i] % (2 * math.pi), abs=1e-6)
        assert m.roll_rad == pytest.approx(s.roll_rad[i], abs=1e-6)
        assert m.pitch_rad == pytest.approx(s.pitch_rad[i], abs=1e-6)
        np.testing.assert_allclose(m.rates_b_radps, s.rates_b_radps[i], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(m.accel_b_mps2, s.accel_b_mps2[i], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(m.vel_ned_mps, s.vel_ned_mps[i], rtol=1e-6, atol=1e-7)
        assert m.lat_deg == pytest.approx(s.lat_deg[i], abs=1e-12)
        assert m.lon_deg == pytest.approx(s.lon_deg[i], abs=1e-12)
        assert m.depth_m == pytest.approx(s.depth_m[i], rel=1e-6)
        assert m.utc_s == pytest.approx(s.utc_s[i], abs=1e-4)
        R_bw = R[i].as_matrix()
        np.testing.assert_allclose(m.vel_b_mps, R_bw.T @ s.vel_ned_mps[i], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(m.accel_ned_mps2, R_bw @ s.accel_b_mps2[i], rtol=1e-5, atol=1e-5)
        g_b = R_bw.T @ [0.0, 0.0, 9.80665]
        np.testing.assert_allclose(m.accel_lin_b_mps2, s.accel_b_mps2[i] + g_b, rtol=1e-5, atol=1e-5)
        q = Rotation.from_quat(m.q_b_to_w, scalar_first=True)
        assert (q.inv() * R[i]).magnitude() < 1e-6
        cog = math.atan2(s.vel_ned_mps[i, 1], s.vel_ned_mps[i, 0]) % (2 * math.pi)
        assert m.cog_rad == pytest.approx(cog, abs=1e-6)
        assert m.ins_user_flags == ("FINE_ALIGNMENT", "NAVIGATION")
        if version >= 3:
            lat = math.radians(s.lat_deg[i])
            earth = R_bw.T @ (EARTH_RATE_RADPS * np.array([math.cos(lat), 0.0, -math.sin(lat)]))
            np.testing.assert_allclose(np.subtract(m.rates_raw_b_radps, m.rates_b_radps), earth, atol=2e-7)


def test_native_values_follow_phins_conventions():
    """On the wire: pitch + bow down, vessel frame forward/port/up, speed north/east/up, lon 0–360,
    quaternion ±(q_x(−roll) ⊗ q_y(−pitch) ⊗ q_z(heading)), PHINS angles (phins.md §1.4, §2.4)."""
    s = samples(n=10)
    emulator = PhinsStdbinEmulator(s, rate_hz=20.0, blocks=ALL_NAV, baud=921600)
    for i, m in enumerate(run(emulator, 1e9)):
        raw = m.raw
        roll, pitch = math.degrees(s.roll_rad[i]), -math.degrees(s.pitch_rad[i])
        assert raw["attitude_heading.pitch_deg"] == pytest.approx(pitch, abs=1e-4)
        assert raw["attitude_heading.roll_deg"] == pytest.approx(roll, abs=1e-4)
        assert 0.0 <= raw["attitude_heading.heading_deg"] < 360.0
        assert raw["speed_geographic_frame.up_m_s"] == pytest.approx(-s.vel_ned_mps[i, 2], rel=1e-6)
        assert raw["raw_acceleration_vessel_frame.xv2_m_s2"] == pytest.approx(-s.accel_b_mps2[i, 1], rel=1e-6)
        assert 0.0 <= raw["position.longitude_deg"] < 360.0
        assert raw["position.altitude_m"] == pytest.approx(-s.depth_m[i], rel=1e-6)
        h = raw["attitude_heading.heading_deg"]
        x, y = Rotation.from_euler("x", -roll, degrees=True), Rotation.from_euler("y", -pitch, degrees=True)
        expected = x * y * Rotation.from_euler("z", h, degrees=True)
        sent = Rotation.from_quat([raw[f"attitude_quaternion.q{k}"] for k in range(4)], scalar_first=True)
        assert (sent.inv() * expected).magnitude() < 1e-5


def test_euler_angle_rates_match_finite_differences_of_the_attitude():
    """heading/roll/pitch rates: propagate R_bw with the body rates and difference the angles."""
    s = samples(n=6, seed=4)
    m = run(PhinsStdbinEmulator(s, 20.0, blocks=["attitude_heading", "heading_roll_pitch_rate"]), 1e9)
    dt = 1e-6
    for i, msg in enumerate(m):
        R0 = Rotation.from_euler("ZYX", [s.heading_rad[i], s.pitch_rad[i], s.roll_rad[i]])
        R1 = R0 * Rotation.from_rotvec(s.rates_b_radps[i] * dt)
        e0, e1 = R0.as_euler("ZYX"), R1.as_euler("ZYX")
        d = (e1 - e0 + math.pi) % (2 * math.pi) - math.pi
        rates = d / dt
        assert msg.heading_rate_radps == pytest.approx(rates[0], rel=1e-4, abs=1e-6)
        assert msg.pitch_rate_radps == pytest.approx(rates[1], rel=1e-4, abs=1e-6)
        assert msg.roll_rate_radps == pytest.approx(rates[2], rel=1e-4, abs=1e-6)


def test_timing_rate_latency_and_counter():
    s = samples(n=41, dt=0.05)  # 2 s of samples at 20 Hz
    emulator = PhinsStdbinEmulator(s, rate_hz=5.0, latency_s=0.02)
    t0 = s.t_s[0]
    assert emulator.poll(t0 + 0.01) == b""  # the first frame is due at t0 + latency
    first = StdbinFramer().feed(emulator.poll(t0 + 0.02))
    assert len(first) == 1 and first[0].message.utc_s == pytest.approx(s.utc_s[0], abs=1e-4)
    rest = StdbinFramer().feed(emulator.poll(t0 + 0.99))  # frames at 0.2, 0.4, 0.6, 0.8 s (+ latency)
    assert [f.message.counter for f in rest] == [1, 2, 3, 4]
    assert [f.message.utc_s for f in rest] == pytest.approx(s.utc_s[[4, 8, 12, 16]], abs=1e-4)
    emulator.receive(b"$anything\r\n", t0 + 1.0)  # listen-only
    more = StdbinFramer().feed(emulator.poll(t0 + 100.0))
    assert len(more) == 6 and emulator.done  # 1.0 … 2.0 s
    assert emulator.poll(t0 + 200.0) == b""
    emulator.reset()
    assert emulator.counter == 0


def test_default_blocks_and_date_rollover():
    s = samples(n=41, dt=0.05)  # starts 2024-02-29 23:59:58: crosses midnight into March 1st
    messages = run(PhinsStdbinEmulator(s, 20.0), 1e9)
    assert {b for b in DEFAULT_BLOCKS} <= {k.split(".")[0] for k in messages[0].raw}
    assert (messages[0].date_day, messages[0].date_month) == (29, 2)
    assert (messages[-1].date_day, messages[-1].date_month, messages[-1].date_year) == (1, 3, 2024)
    assert [m.utc_s for m in messages] == pytest.approx(s.utc_s, abs=1e-4)


def test_configuration_errors():
    s = samples(n=3)
    with pytest.raises(DeviceError, match="more than 115200"):
        PhinsStdbinEmulator(s, rate_hz=200.0)
    with pytest.raises(DeviceError, match="needs protocol version ≥ 3"):
        PhinsStdbinEmulator(s, 1.0, version=2, blocks=["raw_rotation_rate_vessel_frame"])
    with pytest.raises(DeviceError, match="unknown Std Bin block"):
        PhinsStdbinEmulator(s, 1.0, blocks=["attitude"])
    with pytest.raises(DeviceError, match="rate_hz must be > 0"):
        PhinsStdbinEmulator(s, 0.0)
