"""`polecal decode` on the real captures of tests/data: JSON lines, CSV, summaries, clear errors."""

import csv
import io
import json

import pytest

from polecal.cli import main
from tests.paths import TEST_DATA

DATA = TEST_DATA


def decode(capsys, *args):
    code = main(["decode", *map(str, args)])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_mip_capture_detected_and_counted(capsys):
    code, out, err = decode(capsys, DATA / "mip" / "mip_static.bin")
    assert code == 0
    records = [json.loads(line) for line in out.splitlines()]
    expected = json.loads((DATA / "mip" / "mip_static.json").read_text())
    assert len(records) == expected["packet_count"] == 288
    imu = [r for r in records if r["type"] == "mip.imu"]
    assert len(imu) == 286 and all(len(r["accel_mps2"]) == 3 and len(r["gyro_radps"]) == 3 for r in imu)
    first = expected["first_5_packets"][0]
    g = first["scaled_accel"]
    assert imu[0]["accel_mps2"] == pytest.approx([9.80665 * g[k] for k in ("x_g", "y_g", "z_g")], rel=1e-6)
    assert imu[0]["gyro_radps"] == pytest.approx(list(first["scaled_gyro"].values()), rel=1e-6)
    assert imu[0]["offset"] == first["offset"] and imu[0]["roll_rad"] == pytest.approx(
        first["euler_angles"]["roll_rad"], rel=1e-6)
    assert "288 frames" in err and "0 bad checksums" in err and "11 skipped bytes" in err


@pytest.mark.parametrize("name", ["log_STDBIN_V3.log", "log_STDBIN_V5.log"])
def test_stdbin_logs_give_phins_fields(capsys, name):
    code, out, err = decode(capsys, DATA / "stdbin" / name, "--no-raw")
    assert code == 0
    records = [json.loads(line) for line in out.splitlines()]
    expected = json.loads((DATA / "stdbin" / name.replace(".log", ".expected.json")).read_text())
    assert len(records) == expected["frame_count"]
    for r in records:
        assert r["type"] == "stdbin.nav" and "raw" not in r
        for key in ("roll_rad", "pitch_rad", "heading_rad", "vel_ned_mps", "lat_deg", "lon_deg"):
            assert key in r


def test_nmea_samples_and_bad_checksums(capsys):
    code, out, err = decode(capsys, DATA / "nmea" / "phins_samples.txt", "--protocol", "nmea")
    assert code == 0
    types = [json.loads(line)["type"] for line in out.splitlines()]
    assert len(types) == 61 and "nmea.PIXSE,ATITUD" in types
    code, out, err = decode(capsys, DATA / "nmea" / "bad_checksum_samples.txt", "--protocol", "nmea")
    assert code == 1 and out == ""
    assert "5 bad checksums" in err and "no valid frame" in err


def test_csv_has_one_header_and_flattened_vectors(capsys):
    code, out, _ = decode(capsys, DATA / "mip" / "mip_static.bin", "--format", "csv", "--no-raw")
    assert code == 0
    rows = list(csv.DictReader(io.StringIO(out)))
    assert len(rows) == 288
    assert {"type", "accel_mps2.0", "accel_mps2.2", "gyro_radps.1", "offset"} <= set(rows[0])
    assert float(rows[0]["accel_mps2.2"]) == pytest.approx(-9.8, abs=0.1)


def test_not_a_capture_is_a_clear_error(capsys, tmp_path):
    path = tmp_path / "notes.txt"
    path.write_text("this is not a serial capture\n" * 20)
    code, out, err = decode(capsys, path)
    assert code == 1 and "Traceback" not in err and str(path) in err and "not a raw capture" in err
    code, _, err = decode(capsys, tmp_path / "missing.bin")
    assert code == 1 and "no such file" in err


def test_unknown_protocol_is_a_usage_error(capsys):
    code, _, err = decode(capsys, DATA / "mip" / "mip_static.bin", "--protocol", "ubx")
    assert code == 2 and "invalid choice" in err
