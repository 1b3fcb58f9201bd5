"""Geometry and sensor configuration: defaults equal the report, bad files give clear errors."""

import tomllib

import numpy as np
import pytest

from calib import frames
from calib.config import changed_keys, dump_config, load_config, update_config_file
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
        ("[microstrain.noise]\ngyro_white_radps_rthz = -1\n", ["microstrain.noise.gyro_white_radps_rthz = -1",
                                                               "must be ≥ 0.0"]),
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
    with pytest.raises(ConfigError, match="not found.*polecal config init"):
        load_config(tmp_path / "nope.toml")


def test_a_white_noise_of_zero_is_refused_naming_file_section_and_key(tmp_path):
    from fusion.model.noise import ImuNoise

    path = write(tmp_path, "[phins.noise]\nvelocity_mps = 0.004\n[microstrain.noise]\naccel_white_mps2_rthz = 0\n")
    with pytest.raises(ConfigError) as info:
        ImuNoise.from_config(load_config(path))  # the config's range is ≥ 0; the filter needs > 0
    assert f"{path}: [microstrain.noise] accel_white_mps2_rthz = 0" in str(info.value)
    assert "must be positive" in str(info.value)


def test_replace_validates():
    c = load_config()
    assert c.replace("site", latitude_deg=10.0).site.latitude_deg == 10.0
    with pytest.raises(ConfigError, match="not a unit quaternion"):
        c.replace("microstrain", mount_q_b_to_mu=[2.0, 0.0, 0.0, 0.0])


USER_FILE = """\
# polecal settings for AUV Asterx, deck trial 2026-05
[site]
latitude_deg = 47.9          # Brest harbour

[microstrain.noise]
# from the Allan run of 2026-04-30
gyro_white_radps_rthz = 5.0e-4   # measured

[phins]
rate_hz = 20.0               # as configured on the INS
"""


def test_update_keeps_comments_and_layout_and_writes_only_changed_keys(tmp_path):
    path = write(tmp_path, USER_FILE)
    config = load_config(path)
    new = config.replace("microstrain", mount_q_b_to_mu=[1.0, 0.0, 0.0, 0.0], noise={"gyro_white_radps_rthz": 6e-4})
    new = new.replace("calibration", time_offset_s=0.0125, produced_by="polecal align fine dive.mcap")
    changed = update_config_file(path, new)
    assert changed == ["microstrain.mount_q_b_to_mu", "microstrain.noise.gyro_white_radps_rthz",
                       "calibration.time_offset_s", "calibration.produced_by"]
    text = path.read_text()
    for line in USER_FILE.splitlines():  # every line kept, in order, but the one value changed
        if not line.startswith("gyro_white_radps_rthz"):
            assert line in text
    assert "gyro_white_radps_rthz = 0.0006   # measured" in text  # the value replaced, its comment kept
    assert text.index("# polecal settings") == 0 and text.index("[site]") < text.index("[phins]")
    assert "lever_arm_m" not in text and "baud" not in text  # unchanged keys are not written
    assert load_config(path) == new
    assert sorted(p.name for p in tmp_path.iterdir()) == ["polecal.toml"]  # no temporary file left


def test_update_of_a_new_file_writes_only_what_differs_from_the_defaults(tmp_path):
    path = tmp_path / "new.toml"
    new = load_config().replace("site", latitude_deg=-33.9)
    assert update_config_file(path, new) == ["site.latitude_deg"]
    assert tomllib.loads(path.read_text()) == {"site": {"latitude_deg": -33.9}}
    assert load_config(path) == new


def test_an_unchanged_config_leaves_the_file_untouched(tmp_path):
    path = write(tmp_path, USER_FILE)
    before = path.stat().st_mtime_ns
    assert update_config_file(path, load_config(path)) == []
    assert path.read_text() == USER_FILE and path.stat().st_mtime_ns == before


def test_update_removes_an_optional_key_and_keeps_the_file_mode(tmp_path):
    path = write(tmp_path, "[calibration]\ntime_offset_s = 0.01  # old\nclock_skew_ppm = 2.0\n")
    path.chmod(0o640)
    config = load_config(path)
    assert update_config_file(path, config.replace("calibration", time_offset_s=None)) == ["calibration.time_offset_s"]
    assert path.read_text() == "[calibration]\nclock_skew_ppm = 2.0\n"
    assert path.stat().st_mode & 0o777 == 0o640


def test_update_of_an_invalid_user_file_refuses_and_keeps_it(tmp_path):
    path = write(tmp_path, "[microstrain]\nbaudrate = 1\n")
    with pytest.raises(ConfigError, match="unknown key microstrain.baudrate"):
        update_config_file(path, load_config().replace("site", latitude_deg=1.0))
    assert path.read_text() == "[microstrain]\nbaudrate = 1\n"


def test_a_binary_config_file_is_named(tmp_path):
    path = tmp_path / "polecal.toml"
    path.write_bytes(b"[site]\nlatitude_deg = 4\xe9.9\n")
    with pytest.raises(ConfigError, match=r"polecal.toml: not a text config file \(byte 0xe9 at offset 23"):
        load_config(path)


def test_changed_keys_in_declaration_order():
    c = load_config()
    new = c.replace("phins", rate_hz=10.0).replace("microstrain", baud=230400)
    assert changed_keys(c, new) == ["microstrain.baud", "phins.rate_hz"]
