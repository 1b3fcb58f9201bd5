"""Geometry and sensor configuration: defaults equal the report, bad files give clear errors."""

import numpy as np
import pytest

from calib import frames
from calib.config import dump_config, load_config
from calib.errors import ConfigError


def write(tmp_path, text, name="polecal.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_defaults_equal_report_table_1_1_and_eq_1_1():
    c = load_config()
    np.testing.assert_allclose(c.microstrain.lever_arm, [1.958, 0.408, 0.731])
    np.testing.assert_allclose(c.adv.lever_arm, [1.895, 0.408, 0.990])
    np.testing.assert_allclose(c.dvl.forward_lever_arm_m, [0.647, 0.0, 1.060])
    np.testing.assert_allclose(c.dvl.aft_lever_arm_m, [-0.876, 0.0, 1.060])
    assert c.microstrain.lever_arm_tolerance_m[1] == [-0.015, 0.010]
    assert frames.angle_between(c.microstrain.q_b_to_mu, [0, -2 ** -0.5, 0, 2 ** -0.5]) < 1e-7
    np.testing.assert_allclose(c.microstrain.pivot, 0.0)
    np.testing.assert_allclose(c.adv.q_b_to_adv, [1, 0, 0, 0])
    assert c.site.latitude_deg is None


def test_issue_example_file_is_read(tmp_path):
    path = write(tmp_path, """
[microstrain]
lever_arm_m = [1.958, 0.408, 0.731]                       # PHINS centre -> Microstrain, body FSD, metres
mount_q_b_to_mu = [0.0, -0.70710678, 0.0, 0.70710678]     # scalar first
pivot_m = [0.0, 0.0, 0.0]                                 # pole root in body frame
[adv]
lever_arm_m = [1.895, 0.408, 0.990]
mount_q_b_to_adv = [1.0, 0.0, 0.0, 0.0]
[site]
latitude_deg = 47.9                                       # optional
""")
    c = load_config(path)
    assert c.site.latitude_deg == 47.9
    assert c.source == str(path)
    assert c.microstrain.noise.gyro_white_radps_rthz == pytest.approx(np.radians(0.03))


def test_partial_file_keeps_other_defaults(tmp_path):
    c = load_config(write(tmp_path, "[microstrain]\npivot_m = [0.5, 0.4, 0.3]\n"))
    np.testing.assert_allclose(c.microstrain.pivot, [0.5, 0.4, 0.3])
    np.testing.assert_allclose(c.microstrain.lever_arm, [1.958, 0.408, 0.731])


def test_dump_round_trip(tmp_path):
    c = load_config(write(tmp_path, "[site]\nlatitude_deg = -33.5\n[phins]\nprotocol = \"stdbin\"\n"))
    assert load_config(write(tmp_path, dump_config(c), "again.toml")) == c


@pytest.mark.parametrize(
    "text, fragments",
    [
        ("[microstrain]\nlever_armm = [1, 2, 3]\n", ["unknown key microstrain.lever_armm"]),
        ("[mystery]\nx = 1\n", ["unknown key mystery"]),
        ("[microstrain]\nlever_arm_m = [1.0, 2.0]\n", ["microstrain.lever_arm_m", "list of 3"]),
        ("[microstrain]\nmount_q_b_to_mu = [1.0, 0.1, 0.0, 0.0]\n", ["mount_q_b_to_mu", "not a unit quaternion"]),
        ("[adv]\nlever_arm_m = [1.0, nan, 2.0]\n", ["adv.lever_arm_m[1]", "finite", "nan"]),
        ("[adv]\nlever_arm_m = [1895.0, 408.0, 990.0]\n", ["adv.lever_arm_m", "20 m"]),
        ("[site]\nlatitude_deg = 123.0\n", ["site.latitude_deg", "123.0"]),
        ("[phins]\nprotocol = \"ascii\"\n", ["phins.protocol", "nmea", "'ascii'"]),
        ("[microstrain]\nbaud = 115200.5\n", ["microstrain.baud", "integer"]),
        ("[microstrain]\nlever_arm_m = \"1,2,3\"\n", ["microstrain.lever_arm_m"]),
        ("[microstrain\n", ["not valid TOML"]),
    ],
)
def test_bad_files_name_file_key_and_value(tmp_path, text, fragments):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")


def test_replace_validates():
    c = load_config()
    assert c.replace("site", latitude_deg=10.0).site.latitude_deg == 10.0
    with pytest.raises(ConfigError, match="not a unit quaternion"):
        c.replace("microstrain", mount_q_b_to_mu=[2.0, 0.0, 0.0, 0.0])
