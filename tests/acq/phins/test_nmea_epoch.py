"""Bursts → navigation epochs, on the real bursts of the vectors (lines 1–6 and 22–34)."""

import math
from functools import partial

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acq.message import Message
from acq.phins.nmea_codec import decode_sentence, frame_body
from acq.phins.nmea_epoch import EpochAssembler, epoch_fields
from acq.phins.nmea_framer import decode_capture
from tests.paths import TEST_DATA

DATA = TEST_DATA / "nmea"
LINES = (DATA / "phins_samples.txt").read_text().splitlines()
ATL = LINES[0:6]  # HEHDT PHTRO PHLIN PHSPD PHCMP PHINF (R/V Atlantis)
ROCK = LINES[21:34]  # the "PHINS standard" burst (Rock)


def epochs_of(lines, **kw) -> list[Message]:
    assembler, out = EpochAssembler(**kw), []
    for line in lines:
        out += assembler.push(decode_sentence(line))
    return out + assembler.flush()


def test_rock_standard_burst_is_one_epoch_closed_by_ht_sts():
    assembler = EpochAssembler()
    done = [e for line in ROCK for e in assembler.push(decode_sentence(line))]
    assert len(done) == 1 and assembler.flush() == []
    e = done[0].fields
    assert done[0].type == "epoch" and e["sentences"] == tuple(decode_sentence(ln).type for ln in ROCK)
    assert e["heading_rad"] == pytest.approx(math.radians(116.581))
    assert e["roll_rad"] == pytest.approx(math.radians(-1.641))  # port up +, starboard down +
    assert e["pitch_rad"] == pytest.approx(math.radians(0.490))  # iXblue bow-down −0.490 = bow up
    np.testing.assert_array_equal(e["vel_ned_mps"], [-1.243, -0.802, -0.0])
    position = (e["lat_deg"], e["lon_deg"], e["altitude_m"], e["depth_m"])
    assert position == (53.10245714, 8.83994382, -0.115, 0.115)
    assert e["time_utc_s"] == pytest.approx(33 * 60 + 56.016693)
    assert e["heading_std_rad"] == pytest.approx(math.radians(1.997))
    np.testing.assert_array_equal(e["pos_std_m"], [20563.20, 18004.65, 50.00])
    np.testing.assert_array_equal(e["vel_std_ned_mps"], [13.032, 19.747, 10.002])
    assert e["algo_flags"] == ("NAVIGATION", "FINE_ALIGNMENT", "ZERO_ALTITUDE", "ALTITUDE_WAITING")
    assert e["system_flags"] == () and "SYSTEM_OK" in e["ht_flags"]
    assert e["heave_m"] == -0.014 and (e["utm_zone"], e["utm_zone_letter"]) == (32, "U")
    assert done[0].raw["PIXSE,ATITUD"] == {"roll": -1.641, "pitch": -0.490}


def test_atlantis_gyrocompass_burst_is_one_epoch():
    (e,) = epochs_of(ATL)
    f = e.fields
    assert f["sentences"] == ("HEHDT", "PHTRO", "PHLIN", "PHSPD", "PHCMP", "PHINF")
    assert f["heading_rad"] == pytest.approx(math.radians(5.021))
    assert f["pitch_rad"] == pytest.approx(math.radians(1.72))  # M: bow up
    assert f["roll_rad"] == pytest.approx(math.radians(0.34))  # T: port up = starboard down
    assert (f["surge_m"], f["sway_m"], f["heave_m"]) == (0.335, -0.407, -0.542)
    assert f["lat_deg"] == pytest.approx(39 + 56.11 / 60) and f["user_flags"] == ("NAVIGATION",)
    assert f["horizontal_speed_mps"] == pytest.approx(2.01 * 1852 / 3600)


def test_consecutive_bursts_split_at_hehdt_and_at_ht_sts():
    epochs = epochs_of(ROCK + ROCK + ATL + ROCK)
    assert [len(e.fields["sentences"]) for e in epochs] == [13, 13, 6, 13]


def test_lost_hehdt_or_ht_sts_still_split_one_epoch_per_burst():
    no_hehdt = ROCK[1:]
    no_end = ROCK[:-1]
    epochs = epochs_of(no_hehdt + no_hehdt + no_end + no_end + ROCK)
    assert [len(e.fields["sentences"]) for e in epochs] == [12, 12, 12, 12, 13]
    assert "heading_rad" not in epochs[0].fields and "ht_flags" not in epochs[2].fields


def test_input_echoes_unknown_and_malformed_sentences_take_no_part():
    echo = LINES[15:21]  # DEPIN_, LOGDVL ×2, LOGWAT, LOGIN_, LMNIN_ (repeats would split an epoch)
    junk = [frame_body("GPGGA,1").decode(), frame_body("PIXSE,ATITUD,1,x").decode()]
    stream = ROCK[:3] + echo + junk + ROCK[3:]
    assembler, epochs = EpochAssembler(), []
    for line in stream:
        try:
            msg = decode_sentence(line)
        except Exception:  # the malformed one: the framer would hand a "malformed" message
            msg = Message("nmea", "malformed", {})
        epochs += assembler.push(msg)
    assert len(epochs) == 1 and len(epochs[0].fields["sentences"]) == 13


def test_earlier_type_in_precedence_order_wins_a_shared_field():
    hsatit = frame_body("PIXSE,HSATIT,200.000,1.000,2.000,0.500,3.000,1.000,2.000,45.000,1.000,0.700,0.200,"
                        "0.100,0.010,0.020,0.030,0.040,0.050,0.060").decode()[:-2]
    (e,) = epochs_of(["$HEHDT,116.581,T*25", "$PHTRO,1.72,M,0.34,T*4B", hsatit])
    assert e.fields["heading_rad"] == pytest.approx(math.radians(116.581))  # HEHDT over HSATIT
    assert e.fields["roll_rad"] == pytest.approx(math.radians(1.0))  # HSATIT over PHTRO
    np.testing.assert_allclose(e.fields["rates_b_radps"], np.radians([1.0, -2.0, -3.0]))


def test_batch_epoch_columns_on_the_real_bursts():
    data = "".join(ln + "\r\n" for ln in ROCK + ATL + ROCK).encode()
    cols = decode_capture(data)["epoch"]
    assert len(cols["offset"]) == 3 and cols["offset"][0] == 0
    assert list(cols["has.PHINF"]) == [False, True, False]
    assert cols["time_utc_s"][0] == pytest.approx(2036.016693) and math.isnan(cols["time_utc_s"][1])
    np.testing.assert_array_equal(cols["vel_ned_mps"][2], [-1.243, -0.802, -0.0])
    assert cols["user_status"][1] == 0x20000000 and cols["user_status"][0] == 0


@settings(max_examples=80, deadline=None)
@given(bursts=st.lists(st.tuples(st.sampled_from([ROCK, ATL]), st.sets(st.integers(0, 12), max_size=3)),
                       min_size=1, max_size=8))
def test_batch_epochs_equal_streaming_epochs_with_lost_sentences(bursts):
    lines = [ln for burst, lost in bursts for i, ln in enumerate(burst) if i not in lost]
    streaming = epochs_of(lines)
    cols = decode_capture("".join(ln + "\r\n" for ln in lines).encode())["epoch"]
    assert [tuple(s) for s in cols["sentences"]] == [e.fields["sentences"] for e in streaming]
    for name in ("heading_rad", "roll_rad", "time_utc_s", "lat_deg", "user_status"):
        if name in cols:
            want = [e.fields.get(name, math.nan if cols[name].dtype.kind == "f" else 0) for e in streaming]
            np.testing.assert_array_equal(cols[name], want)


@settings(max_examples=60, deadline=None)
@given(bursts=st.lists(st.tuples(st.sampled_from([ROCK, ATL]), st.sets(st.integers(0, 12), max_size=3)),
                       min_size=1, max_size=6),
       keys=st.lists(st.sampled_from(["heading_rad", "roll_rad", "pitch_rad", "time_utc_s", "lat_deg", "depth_m",
                                      "vel_ned_mps", "rates_b_radps", "user_status", "no_such_field"]),
                     min_size=1, max_size=5, unique=True))
def test_an_assembler_merging_a_few_fields_gives_the_epochs_fields(bursts, keys):
    """``merge=epoch_fields`` (what a reader of a few fields uses): the same bursts, and each one's
    fields ``keys`` as the full epoch has them, precedence included (real bursts, sentences lost)."""
    lines = [ln for burst, lost in bursts for i, ln in enumerate(burst) if i not in lost]
    full = epochs_of(lines)
    few = epochs_of(lines, merge=partial(epoch_fields, keys=keys))
    assert len(few) == len(full)
    for got, epoch in zip(few, full, strict=True):
        assert set(got) == {k for k in keys if k in epoch.fields}
        for k, value in got.items():
            np.testing.assert_array_equal(value, epoch.fields[k])
