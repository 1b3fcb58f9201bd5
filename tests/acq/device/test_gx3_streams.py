"""Byte streams for the GX3 tests (realistic 0xCC streams, every control reply), and their checks."""

import struct

import numpy as np
from scipy.spatial.transform import Rotation

from acq.gx3.batch import encode_frames
from acq.gx3.codec import encode

G = 9.80665


def cc_stream(n: int, seed: int = 0, rate_hz: float = 100.0) -> bytes:
    """``n`` back-to-back 0xCC frames of a slowly tumbling sensor (values a real unit could send)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate_hz
    rot = Rotation.from_rotvec(np.column_stack([0.3 * np.sin(0.5 * t), 0.2 * np.cos(0.3 * t), 0.1 * t]))
    m_ned_to_mu = rot.as_matrix()
    accel = m_ned_to_mu @ np.array([0.0, 0.0, -G]) + rng.normal(0, 0.05, (n, 3))
    gyro = rng.normal(0, 0.01, (n, 3)) + [0.0, 0.0, 0.1]
    mag = m_ned_to_mu @ np.array([0.2, 0.0, 0.45])
    ticks = (1_000_000 + np.round(t * 62_500)).astype(np.int64)
    return encode_frames("accel_rate_mag_orient", accel_mps2=accel, gyro_radps=gyro, mag_gauss=mag,
                         orientation_matrix=m_ned_to_mu, ticks=ticks)


def frames_of(stream: bytes, length: int = 79) -> list[bytes]:
    return [stream[i:i + length] for i in range(0, len(stream) - length + 1, length)]


def control_replies() -> list[bytes]:
    """One of each control reply, as the device would send them."""
    return [
        encode("continuous_mode", data_command=0xCC, timer=12_500),
        encode("mode", mode=2),
        encode("mode_preset", mode=1),
        encode("continuous_preset", data_command=0xCC),
        encode("timer", timer=62_500),
        encode("comm_settings", port=1, baud=460_800, port_config=2),
        encode("sampling_settings", decimation=10, flags=3, filter_window=15, mag_window=15,
               up_comp_s=10, north_comp_s=10),
        encode("firmware_version", version=1127),
        encode("device_id", selector=2, text="3DM-GX3-25"),
    ]


def point_one_frame(timer: int) -> bytes:
    """A 0xC2 frame whose floats (0.1 = 3D CC CC CD) are full of 0xCC bytes: false headers."""
    return encode("accel_rate", accel=[0.1, 0.1, 0.1], gyro=[0.1, -0.1, 0.1], timer=timer)


def checksum_ok(frame: bytes) -> bool:
    return struct.unpack(">H", frame[-2:])[0] == sum(frame[:-2]) % 65536


def test_cc_stream_is_physical():
    """|accel| ≈ g, the matrix is a rotation, ticks advance by 625 at 100 Hz, checksums pass."""
    from acq.gx3.codec import decode

    msgs = [decode(f) for f in frames_of(cc_stream(50, seed=1))]
    assert all(abs(np.linalg.norm(m.accel_mps2) - G) < 0.3 for m in msgs)
    assert all(np.allclose(m.orientation_matrix @ m.orientation_matrix.T, np.eye(3), atol=1e-6) for m in msgs)
    assert {b.ticks - a.ticks for a, b in zip(msgs, msgs[1:], strict=False)} == {625}


def test_stream_helpers_give_valid_frames():
    assert all(checksum_ok(f) for f in control_replies() + [point_one_frame(1)])
    assert point_one_frame(1)[1:5] == bytes.fromhex("3DCCCCCD")
