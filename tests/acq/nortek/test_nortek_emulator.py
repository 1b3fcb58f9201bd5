"""Vector emulator: its bytes, through the framer, give back the samples it was fed; pyserial over a pty."""

import time

import numpy as np
import pytest
import serial
from scipy.spatial.transform import Rotation

from acq.errors import ProtocolError
from acq.link.pty_device import PtyDevice
from acq.nortek.batch import decode_capture
from acq.nortek.emulator import VectorEmulator
from acq.nortek.framer import NortekFramer
from acq.samples import AdvSamples, ImuSamples

G = 9.80665


def adv_samples(n=200, rate=16.0, seed=3, spread=2.5):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    return AdvSamples(t_s=t, vel_xyz_mps=rng.uniform(-spread, spread, (n, 3)),
                      correlation_pct=rng.uniform(0, 100, (n, 3)), pressure_dbar=rng.uniform(0, 600, n))


def stream(emu, until, step=0.05):
    framer = NortekFramer()
    frames = []
    for now in np.arange(0.0, until + step, step):
        frames += framer.feed(emu.poll(float(now)))
    frames += framer.flush()
    assert framer.stats.skipped_bytes == 0 and framer.stats.bad_checksums == 0
    return frames


def of_type(frames, kind):
    return [f.message for f in frames if f.message.type == kind]


@pytest.mark.parametrize("scale", [1.0, 0.1])
def test_xyz_round_trip_within_resolution(scale):
    samples = adv_samples(spread=3.2 if scale == 0.1 else 20.0)
    frames = stream(VectorEmulator(samples, vel_scale_mm=scale), 13.0)
    vel = of_type(frames, "velocity")
    assert len(vel) == len(samples)
    got = np.array([m.vel_mps for m in vel])
    assert np.abs(got - samples.vel_xyz_mps).max() <= 0.5 * scale * 1e-3 + 1e-12
    assert {m.coord_system for m in vel} == {"xyz"} and {m.vel_scale_mm for m in vel} == {scale}
    assert np.array_equal([m.corr_pct for m in vel], np.rint(samples.correlation_pct))
    assert np.allclose([m.pressure_dbar for m in vel], samples.pressure_dbar, rtol=0, atol=0.0005 + 1e-9)
    assert [m.count for m in vel] == [i % 256 for i in range(len(vel))]


@pytest.mark.parametrize("scale", [1.0, 0.1])
def test_beam_coordinates_use_the_head_matrix(scale):
    samples = adv_samples(spread=1.0)
    frames = stream(VectorEmulator(samples, coord_system="beam", vel_scale_mm=scale), 13.0)
    (head,) = of_type(frames, "head_config")
    t = np.asarray(head.raw["beam2inst"]) / 4096.0  # v_xyz = T · v_beam (phins.md §4, DOLFYN)
    beam = np.array([m.vel_mps for m in of_type(frames, "velocity")])
    assert {m.coord_system for m in of_type(frames, "velocity")} == {"beam"}
    expected_beam = np.linalg.inv(t) @ samples.vel_xyz_mps.T
    assert np.abs(beam.T - expected_beam).max() <= 0.5 * scale * 1e-3 + 1e-12
    xyz = (t @ beam.T).T
    assert np.abs(xyz - samples.vel_xyz_mps).max() <= 0.5 * scale * 1e-3 * np.abs(t).sum(axis=1).max() + 1e-12


def test_configuration_first_then_header_then_data_with_system_once_a_second():
    emu = VectorEmulator(adv_samples(n=80, rate=32.0), rate_hz=32.0, clock_epoch_s=1_439_271_000.0)
    frames = stream(emu, 3.0)
    assert [f.message.type for f in frames[:5]] == ["hardware_config", "head_config", "user_config",
                                                     "velocity_header", "system"]
    user = frames[2].message
    settings = (user.fs_hz, user.coord_system, user.avg_interval, user.sampling_mode)
    assert settings == (32.0, "xyz", 16, "continuous")
    systems = of_type(frames, "system")
    assert [s.clock_s for s in systems] == [1_439_271_000.0 + k for k in range(len(systems))]
    assert len(systems) == 3 and systems[0].clock_iso == "2015-08-11T05:30:00"
    types = [f.message.type for f in frames[4:]]
    assert types.count("velocity") == 80 and types[:2] == ["system", "velocity"]


def test_output_waits_for_the_sample_times_and_decimates():
    emu = VectorEmulator(adv_samples(n=64, rate=32.0), rate_hz=16.0)
    framer = NortekFramer()
    early = framer.feed(emu.poll(0.49))
    assert len(of_type(early, "velocity")) == 8  # t = 0, 1/16 … 7/16 s: every other 32 Hz sample
    late = framer.feed(emu.poll(10.0))
    assert len(of_type(late, "velocity")) == 24


def test_emulator_ignores_input():
    a, b = VectorEmulator(adv_samples()), VectorEmulator(adv_samples())
    out_a, out_b = bytearray(), bytearray()
    rng = np.random.default_rng(0)
    for now in np.arange(0, 5, 0.1):
        b.receive(rng.integers(0, 256, 17, dtype=np.uint8).tobytes() + b"@@@@@@K1W%!Q", float(now))
        out_a += a.poll(float(now))
        out_b += b.poll(float(now))
    assert out_a == out_b and b.ignored_bytes == 50 * 29


def test_reset_resends_the_configuration_and_restarts_the_count():
    emu = VectorEmulator(adv_samples())
    framer = NortekFramer()
    before = framer.feed(emu.poll(2.0))
    emu.reset(2.0)
    after = framer.feed(emu.poll(4.0))
    assert of_type(before, "velocity")[-1].count == 32
    assert [f.message.type for f in after[:4]] == ["hardware_config", "head_config", "user_config",
                                                    "velocity_header"]
    assert of_type(after, "velocity")[0].count == 0 and emu.resets == 1


def test_clipping_is_counted_and_bad_settings_refused():
    samples = adv_samples(n=20, spread=1.0)
    fast = AdvSamples(samples.t_s, samples.vel_xyz_mps * 10, samples.correlation_pct, samples.pressure_dbar)
    emu = VectorEmulator(fast, vel_scale_mm=0.1)
    vel = of_type(stream(emu, 2.0), "velocity")
    assert emu.clipped_samples > 0 and max(np.abs(m.raw["vel"]).max() for m in vel) == 32767
    for kwargs, match in (({"coord_system": "enu"}, "attitude"), ({"rate_hz": 10.0}, "512 / n"),
                          ({"vel_scale_mm": 0.5}, "1.0 or 0.1"), ({"clock_epoch_s": 0.0}, "2000–2099")):
        with pytest.raises(ProtocolError, match=match):
            VectorEmulator(samples, **kwargs)
    short = AdvSamples(samples.t_s, samples.vel_xyz_mps[:5], samples.correlation_pct, samples.pressure_dbar)
    with pytest.raises(ProtocolError, match="vel_xyz_mps must have shape"):
        VectorEmulator(short)


def test_fed_by_the_truth_simulator_with_imu():
    from fusion.sim.simulator import simulate

    run = simulate("dive", duration_s=3.0, seed=2)
    adv, gx3 = run.adv, run.gx3
    emu = VectorEmulator(adv, with_imu=True, imu_samples=gx3)
    frames = stream(emu, adv.t_s[-1] + 0.1)
    vel, imu = of_type(frames, "velocity"), of_type(frames, "imu")
    assert len(vel) == len(imu) == len(adv)
    assert np.abs(np.array([m.vel_mps for m in vel]) - adv.vel_xyz_mps).max() <= 0.0005 + 1e-12
    assert [m.ensemble_count for m in imu] == [m.count for m in vel]
    index = np.clip(np.searchsorted(gx3.t_s, adv.t_s, side="right") - 1, 0, None)
    assert [m.ticks for m in imu] == np.asarray(gx3.ticks)[index].tolist()
    f32 = np.finfo(np.float32)
    assert np.allclose([m.accel_mps2 for m in imu], gx3.accel_mps2[index], rtol=f32.eps, atol=f32.tiny)
    assert np.allclose([m.gyro_radps for m in imu], gx3.gyro_radps[index], rtol=f32.eps, atol=f32.tiny)
    assert {m.ahrs_checksum_ok for m in imu} == {True}
    cap = decode_capture(b"".join(f.raw for f in frames))
    assert np.array_equal(cap.velocity["vel_mps"], [m.vel_mps for m in vel])


def test_imu_orientation_matrix_maps_ned_to_the_instrument():
    samples = adv_samples(n=4)
    q_mu_to_w = Rotation.from_euler("ZYX", [0.3, 0.1, -0.2]).as_quat(scalar_first=True)
    imu = ImuSamples(t_s=np.array([0.0]), ticks=np.array([4242], dtype=np.uint32),
                     gyro_radps=np.zeros((1, 3)), accel_mps2=np.array([[0.0, 0.0, -G]]),
                     q_mu_to_w=q_mu_to_w[None, :])
    (m, *_) = of_type(stream(VectorEmulator(samples, with_imu=True, imu_samples=imu), 0.3), "imu")
    v_ned = np.array([1.0, 2.0, 3.0])
    v_mu = Rotation.from_quat(q_mu_to_w, scalar_first=True).inv().apply(v_ned)
    assert np.allclose(m.orientation_matrix @ v_ned, v_mu, atol=1e-6) and m.ticks == 4242
    level = of_type(stream(VectorEmulator(samples, with_imu=True), 0.3), "imu")[0]
    assert np.allclose(level.accel_mps2, [0, 0, -G], rtol=1e-7)
    assert np.array_equal(level.orientation_matrix, np.eye(3))


def test_pyserial_client_over_pty():
    samples = adv_samples(n=400, rate=64.0)
    # the stream starts 0.4 s after the pty, once the client has the port open (pyserial's open
    # discards what arrived before, as a host attaching late misses the configuration records)
    with PtyDevice(VectorEmulator(samples, rate_hz=64.0, with_imu=True), "adv", time_offset_s=-0.4) as dev:
        with serial.Serial(dev.path, 115200, timeout=0.02) as port:
            got, end = bytearray(), time.monotonic() + 1.0
            while time.monotonic() < end:
                got += port.read(4096)
    framer = NortekFramer()
    frames = framer.feed(bytes(got))
    types = [f.message.type for f in frames]
    assert types[:4] == ["hardware_config", "head_config", "user_config", "velocity_header"]
    vel = of_type(frames, "velocity")
    assert len(vel) >= 20 and types.count("imu") >= 19
    assert np.abs(np.array([m.vel_mps for m in vel]) - samples.vel_xyz_mps[:len(vel)]).max() <= 0.0005 + 1e-12
    assert framer.stats.skipped_bytes == 0 and framer.stats.bad_checksums == 0
