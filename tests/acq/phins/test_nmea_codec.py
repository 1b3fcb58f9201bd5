"""PHINS NMEA codec: every real sentence of the vectors, sign conventions, round trips, errors.

Truth: tests/data/nmea (phins_samples.txt + .expected.json, bad_checksum_samples.txt; sources and
licences in its README.md) and the conventions of /work/shared/reference/phins.md §1.4.
"""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acq.errors import ProtocolError
from acq.phins.nmea_codec import (
    checksum,
    decode_body,
    decode_sentence,
    encode,
    encode_message,
    encode_si,
    frame_body,
)
from acq.phins.nmea_table import SENTENCES, Clock, Fixed, Hex, Int, Letter, Text
from calib.frames import quat_from_rph, rotate
from tests.paths import TEST_DATA

DATA = TEST_DATA / "nmea"
LINES = (DATA / "phins_samples.txt").read_text().splitlines()
EXPECTED = json.loads((DATA / "phins_samples.expected.json").read_text())
BAD_LINES = (DATA / "bad_checksum_samples.txt").read_text().splitlines()


def xor_checksum(text: str) -> int:
    """phins.md §1.1 written out: XOR of every byte between '$' and '*'."""
    value = 0
    for ch in text[1:text.index("*")].encode("ascii"):
        value ^= ch
    return value


def same_float(a: float, b: float) -> bool:
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


# --------------------------------------------------------------------------------------------
# real sentences (vectors)


def test_vector_file_is_what_the_readme_says():
    assert len(LINES) == EXPECTED["count"] == 61
    assert all(xor_checksum(line) == int(line[-2:], 16) for line in LINES)


@pytest.mark.parametrize("line", LINES, ids=[f"line{i + 1}" for i in range(len(LINES))])
def test_every_real_sentence_decodes_to_the_expected_values(line):
    expected = EXPECTED["sentences"][line]
    msg = decode_sentence(line)
    assert msg.protocol == "nmea" and msg.type == expected["type"]
    raw, si = msg.raw, msg.fields
    for name, want in expected["fields"].items():
        if name == "longitude_signed_derived":
            assert si["lon_deg"] == pytest.approx(want["value"], abs=1e-9)
        elif name == "pitch_signed_bow_down_positive":
            assert si["pitch_rad"] == pytest.approx(-math.radians(want["value"]), abs=1e-12)
        elif name == "roll_signed_port_up_positive":
            assert si["roll_rad"] == pytest.approx(math.radians(want["value"]), abs=1e-12)
        elif name == "latitude_text":
            assert raw["latitude_ddmm"] == float(want)
        elif name in ("latitude_degrees_part", "latitude_minutes_part"):
            continue  # covered by latitude_decimal
        elif name == "latitude_decimal":
            assert si["lat_deg"] == pytest.approx(want["value"], abs=1e-12)
        elif name == "combined_64bit":
            status = {"PIXSE,ALGSTS": "algo_status", "PIXSE,STATUS": "system_status"}[msg.type]
            assert si[status] == want["value"]
        elif isinstance(want, dict) and "value" in want and "hex" not in want:
            assert same_float(raw[name], want["value"]), name
        elif isinstance(want, dict) and "hex" in want:
            assert raw[name] == want["value"] == int(want["hex"], 16)
            assert [b for b in range(32) if raw[name] >> b & 1] == want["bits_set"]
        elif isinstance(want, dict) and "text" in want:
            assert raw[name] == want["text"]
            seconds = [v for k, v in si.items() if k in ("time_utc_s", "validity_time_s")]
            assert seconds == [pytest.approx(want["seconds_of_day"], abs=1e-9)]
        else:
            assert raw[name] == want, name


def test_bad_checksum_samples_are_rejected_naming_the_correct_checksum():
    bad = EXPECTED["bad_checksum_samples"]
    assert len(BAD_LINES) == 5
    for line in BAD_LINES:
        assert f"{checksum(line[1:-3]):02X}" == bad[line]["computed"]
        with pytest.raises(ProtocolError, match=f"checksum {bad[line]['transmitted']} does not match "
                                                f"{bad[line]['computed']}"):
            decode_sentence(line)


@pytest.mark.parametrize("line", [ln for ln in LINES if not ln.startswith("$HEHDT,") or ln.count(".") != 1
                                  or len(ln.split(",")[1].split(".")[1]) == 3])
def test_decode_then_encode_gives_back_the_exact_sentence(line):
    # The table prints each field as the device does (HEHDT with 3 decimals: the 2-decimal
    # samples come from other configurations and are left out).
    assert encode_message(decode_sentence(line)) == (line + "\r\n").encode()


def test_hehdt_with_two_decimals_decodes_and_reencodes_with_three():
    msg = decode_sentence("$HEHDT,41.87,T*25")
    assert encode_message(msg) == frame_body("HEHDT,41.870,T")


# --------------------------------------------------------------------------------------------
# conventions at the decoder boundary (phins.md §1.4 → DESIGN.md §3)


def body_axes_in_ned(msg_fields, heading_rad=0.0):
    q_bw = quat_from_rph(msg_fields["roll_rad"], msg_fields["pitch_rad"], heading_rad)
    return rotate(q_bw, np.eye(3))  # rows: forward, starboard, down axes of b in NED


def test_port_up_roll_is_starboard_down_and_bow_down_pitch_is_negative():
    port_up = decode_sentence(frame_body("PIXSE,ATITUD,10.000,0.000")).fields
    fwd, stbd, _ = body_axes_in_ned(port_up)
    assert port_up["roll_rad"] == pytest.approx(math.radians(10.0))
    assert stbd[2] > 0.17  # starboard axis points down: port side up
    bow_down = decode_sentence(frame_body("PIXSE,ATITUD,0.000,5.000")).fields
    fwd, _, _ = body_axes_in_ned(bow_down)
    assert bow_down["pitch_rad"] == pytest.approx(-math.radians(5.0))
    assert fwd[2] > 0.08  # forward axis points down: bow down


def test_phtro_letters_agree_with_atitud_signs():
    # M bow up / P bow down, T port up / B port down (phins.md §1.5)
    m = decode_sentence(frame_body("PHTRO,1.72,M,0.34,T")).fields
    assert m["pitch_rad"] == pytest.approx(math.radians(1.72))
    assert m["roll_rad"] == pytest.approx(math.radians(0.34))
    p = decode_sentence(frame_body("PHTRO,10.37,P,2.00,B")).fields
    a = decode_sentence(frame_body("PIXSE,ATITUD,-2.000,10.370")).fields
    assert p["pitch_rad"] == pytest.approx(a["pitch_rad"]) and p["roll_rad"] == pytest.approx(a["roll_rad"])


def test_speed_east_north_up_becomes_ned():
    f = decode_sentence("$PIXSE,SPEED_,0.972,1.082,0.412*61").fields
    np.testing.assert_array_equal(f["vel_ned_mps"], [1.082, 0.972, -0.412])
    s = decode_sentence("$PIXSE,STDSPD,19.747,13.032,10.002*41").fields
    np.testing.assert_array_equal(s["vel_std_ned_mps"], [13.032, 19.747, 10.002])


def test_position_longitude_is_signed_and_depth_is_minus_altitude():
    f = decode_sentence("$PIXSE,POSITI,-15.14096288,186.22231161,0.033*79").fields
    assert f["lon_deg"] == pytest.approx(186.22231161 - 360.0, abs=1e-12)
    f = decode_sentence("$PIXSE,POSITI,39.27301545,14.38044597,-731.923*4D").fields
    assert f["lon_deg"] == 14.38044597 and f["altitude_m"] == -731.923 and f["depth_m"] == 731.923
    assert decode_sentence(frame_body("PIXSE,POSITI,0.0,180.0,0.0")).fields["lon_deg"] == 180.0
    assert decode_sentence(frame_body("PIXSE,POSITI,0.0,360.0,0.0")).fields["lon_deg"] == 0.0


def test_heading_is_clockwise_from_north_in_radians():
    f = decode_sentence("$HEHDT,116.581,T*25").fields
    assert f["heading_rad"] == pytest.approx(math.radians(116.581), abs=1e-15)


def test_hsatit_body_rates_and_speeds_become_forward_starboard_down():
    # fields: heading, roll, pitch, heave, XV3, XV1, XV2 rate, course, speed, XV1..3 speed, stds (§1.6)
    body = "PIXSE,HSATIT,10.000,1.000,2.000,0.500,3.000,1.000,2.000,45.000,1.000,0.700,0.200,0.100," \
           "0.010,0.020,0.030,0.040,0.050,0.060"
    f = decode_sentence(frame_body(body)).fields
    np.testing.assert_allclose(f["rates_b_radps"], np.radians([1.0, -2.0, -3.0]), rtol=0, atol=1e-15)
    np.testing.assert_allclose(f["vel_b_mps"], [0.7, -0.2, -0.1], rtol=0, atol=1e-15)
    assert f["pitch_rad"] == pytest.approx(-math.radians(2.0)) and f["heave_m"] == -0.5
    np.testing.assert_array_equal(f["vel_std_ned_mps"], [0.04, 0.05, 0.06])


def test_heave_surge_sway_become_forward_starboard_down():
    f = decode_sentence("$PIXSE,HEAVE_,-0.211,0.031,-6.256*7E").fields
    assert (f["surge_m"], f["sway_m"], f["heave_m"]) == (-0.211, -0.031, 6.256)


def test_phoct_rate_of_turn_in_rad_per_second():
    f = decode_sentence(LINES[57]).fields
    assert f["heading_rate_radps"] == pytest.approx(math.radians(-8.03) / 60.0)
    assert f["time_utc_s"] == pytest.approx(69981.4) and f["pitch_rad"] == pytest.approx(math.radians(3.105))


def test_status_words_decode_to_named_flags():
    assert decode_sentence("$PHINF,20000000*77").fields["user_flags"] == ("NAVIGATION",)
    f = decode_sentence("$PIXSE,ALGSTS,00000045,00004000*60").fields
    assert f["algo_flags"] == ("NAVIGATION", "FINE_ALIGNMENT", "ZERO_ALTITUDE", "ALTITUDE_WAITING")


# --------------------------------------------------------------------------------------------
# unknown, malformed, empty


def test_unknown_well_formed_sentence_is_an_unknown_message():
    msg = decode_sentence(frame_body("GPGGA,1,2,,3"))
    assert msg.type == "unknown" and msg.fields["sentence"] == "GPGGA"
    assert msg.fields["tokens"] == ("1", "2", "", "3")
    assert decode_body("PIXSE,DDRECK,1,2").fields["sentence"] == "PIXSE,DDRECK"


@pytest.mark.parametrize("body, match", [
    ("PIXSE,ATITUD,1.0,abc", r"PIXSE,ATITUD field 2 'pitch'"),
    ("PIXSE,ATITUD,1.0,2.0,3.0", "expected 2 fields, got 3"),
    ("PIXSE,ALGSTS,0000004G,00000000", r"field 1 'word1_lsb'.*8 hexadecimal"),
    ("PIXSE,TIME__,246161.000", r"'time'.*hhmmss"),
    ("PHTRO,1.0,X,2.0,T", r"'pitch_letter'"),
])
def test_malformed_fields_raise_protocol_error_naming_the_field(body, match):
    with pytest.raises(ProtocolError, match=match):
        decode_sentence(frame_body(body))


@pytest.mark.parametrize("line, match", [
    ("PIXSE,ATITUD,1,2", "not framed"), ("$PIXSE,ATITUD,1,2*4", "not framed"),
    ("$PIXSE,ATITUD,1,2*ZZ", "not hexadecimal"),
])
def test_bad_framing_raises_protocol_error(line, match):
    with pytest.raises(ProtocolError, match=match):
        decode_sentence(line)


def test_empty_numeric_field_decodes_to_nan_and_encodes_back_empty():
    line = frame_body("PIXSE,ATITUD,,1.500")
    msg = decode_sentence(line)
    assert math.isnan(msg.fields["roll_rad"]) and msg.fields["pitch_rad"] == pytest.approx(math.radians(-1.5))
    assert encode_message(msg) == line


def test_encode_errors_name_the_problem():
    with pytest.raises(ValueError, match="no value for field 'pitch'"):
        encode("PIXSE,ATITUD", {"roll": 1.0})
    with pytest.raises(ValueError, match="unknown NMEA sentence type 'PIXSE,NOPE__'"):
        encode_si("PIXSE,NOPE__", {})
    with pytest.raises(ValueError, match="must not contain"):
        frame_body("A*B")


# --------------------------------------------------------------------------------------------
# encode → decode round trips for every sentence type (hypothesis)

_TEXT = st.text(alphabet="ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789.-_ ", min_size=1, max_size=8)


def _clock_text(decimals: int, leap: bool):
    seconds = st.integers(0, 60 if leap else 59)
    frac = st.integers(0, 10 ** decimals - 1)
    return st.builds(lambda h, m, s, f: f"{h:02d}{m:02d}{s:02d}" + (f".{f:0{decimals}d}" if decimals else ""),
                     st.integers(0, 23), st.integers(0, 59), seconds, frac)


def _value(name: str, kind, leap: bool):
    """Raw values exactly representable at the printed precision (so text round trips)."""
    if isinstance(kind, Fixed):
        scale = 10 ** kind.decimals
        if name in ("heading_true", "heading", "course", "longitude"):
            return st.integers(0, 360 * scale - 1).map(lambda k: k / scale)
        if name in ("pitch_magnitude", "roll_magnitude"):  # 0 has no direction letter
            return st.integers(1, 180 * scale).map(lambda k: k / scale)
        if name == "latitude_ddmm":  # dd, mm.mm with mm < 60; 0 has no hemisphere
            return st.tuples(st.integers(0, 89), st.integers(0, 5999)).filter(lambda t: t != (0, 0)).map(
                lambda t: (t[0] * 10000 + t[1]) / 100)
        if name == "latitude":
            return st.integers(-90 * scale, 90 * scale).map(lambda k: k / scale)
        return st.integers(-99 * scale, 99 * scale).map(lambda k: k / scale)
    if isinstance(kind, Hex):
        return st.integers(0, 2**32 - 1)
    if isinstance(kind, Int):
        return st.integers(1, 60)
    if isinstance(kind, Letter):
        return st.sampled_from(sorted(kind.choices))
    if isinstance(kind, Clock):
        return _clock_text(kind.decimals, leap)
    assert isinstance(kind, Text)
    return _TEXT


def raw_values(type_: str, leap: bool = True):
    return st.fixed_dictionaries({f.name: _value(f.name, f.kind, leap) for f in SENTENCES[type_].fields})


@pytest.mark.parametrize("type_", sorted(SENTENCES))
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_raw_encode_decode_round_trip(type_, data):
    raw = data.draw(raw_values(type_))
    line = encode(type_, raw)
    assert xor_checksum(line.decode()) == int(line[-4:-2], 16) and line.endswith(b"\r\n")
    msg = decode_sentence(line)
    assert msg.type == type_ and dict(msg.raw) == raw
    assert encode_message(msg) == line


@pytest.mark.parametrize("type_", sorted(SENTENCES))
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_si_encode_is_the_exact_inverse_of_decode(type_, data):
    raw = data.draw(raw_values(type_, leap=False))
    line = encode(type_, raw)
    fields = decode_sentence(line).fields
    assert encode_si(type_, fields) == line
