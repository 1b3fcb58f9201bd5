"""PHINS status words → named flags (acq.phins.status), against phins.md §1.3/§1.7 and the vectors."""

import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from acq.phins import status as ps
from tests.paths import TEST_DATA

DATA = TEST_DATA / "nmea"
EXPECTED = json.loads((DATA / "phins_samples.expected.json").read_text())
TABLES = [ps.ALGO_WORD1, ps.ALGO_WORD2, ps.SYSTEM_WORD1, ps.SYSTEM_WORD2, ps.USER, ps.HIGH_LEVEL]


def bits_of(flags, table):
    return sorted(table.bit(f) for f in flags)


def test_vector_status_words_decode_to_the_listed_bits():
    words = {"PIXSE,ALGSTS": (ps.ALGO_WORD1, ps.ALGO_WORD2), "PHINF": (ps.USER,),
             "PIXSE,STATUS": (ps.SYSTEM_WORD1, ps.SYSTEM_WORD2), "PIXSE,HT_STS": (ps.HIGH_LEVEL,)}
    seen = 0
    for sentence in EXPECTED["sentences"].values():
        tables = words.get(sentence["type"])
        if tables is None:
            continue
        values = [v for v in sentence["fields"].values() if isinstance(v, dict) and "bits_set" in v]
        for table, value in zip(tables, values, strict=True):
            assert bits_of(ps.decode_bits(value["value"], table), table) == value["bits_set"]
            seen += 1
    assert seen == 14  # 3 ALGSTS and 2 STATUS (two words each), 2 PHINF, 2 HT_STS


@pytest.mark.parametrize("word, flags", [
    (0x20000000, ("NAVIGATION",)),  # ATL $PHINF sample (phins.md §1.5)
    (0x4C000000, ("HRP_INVALID", "ALIGNMENT", "DEGRADED")),  # unaligned unit (phins.md §1.7)
    (0x30000000, ("FINE_ALIGNMENT", "NAVIGATION")),  # V5 pcap (phins.md §1.7)
])
def test_user_status_samples_from_the_reference(word, flags):
    assert ps.user_flags(word) == flags


def test_algo_status_start_up_sequence_from_the_reference():
    # TROX: 0x02 coarse alignment → 0x07 → 0x05 navigation + fine alignment (phins.md §1.7)
    assert ps.algo_flags(0x02, 0) == ("ALIGNMENT",)
    assert ps.algo_flags(0x07, 0) == ("NAVIGATION", "ALIGNMENT", "FINE_ALIGNMENT")
    assert ps.algo_flags(0x05, 0) == ("NAVIGATION", "FINE_ALIGNMENT")


def test_unpositioned_unit_waits_for_position():
    # ITA $PIXSE,STATUS,00000000,00200000 from a unit with POSITI 0,0 (phins.md §1.3)
    assert ps.system_flags(0, 0x00200000) == ("WAIT_FOR_POSITION",)


def test_high_level_sample_is_all_ok_with_no_aiding_sensors():
    flags = ps.high_level_flags(0xFFFD5551)
    assert "SYSTEM_OK" in flags and not any(f.endswith("_ERROR") for f in flags)
    assert {f for f in flags if f.startswith("NO_")} == {
        f"NO_{s}_DETECTED" for s in ("GPS1", "GPS2", "MANUAL_GPS", "DVL_BOTTOM_TRACK", "DVL_WATER_TRACK",
                                     "EMLOG", "DEPTH", "USBL", "LBL", "ALTITUDE", "UTC_SYNC", "PPS_SYNC",
                                     "CTD")}


def test_algo_word1_sensor_quartets_and_word2_layout():
    assert ps.decode_bits(0xF << 20, ps.ALGO_WORD1) == ("DEPTH_RECEIVED", "DEPTH_VALID", "DEPTH_WAITING",
                                                        "DEPTH_REJECTED")
    assert ps.decode_bits(0x3 << 16, ps.ALGO_WORD2) == ("ZUPT_ACTIVATED", "ZUPT_VALID")
    assert ps.decode_bits(1 << 31, ps.ALGO_WORD1) == ("HEAVE_INITIALISATION",)


def test_unnamed_bits_keep_their_number():
    assert ps.decode_bits(1 << 13, ps.SYSTEM_WORD2) == ("SYSTEM2_BIT13",)
    assert ps.encode_bits(("SYSTEM2_BIT13",), ps.SYSTEM_WORD2) == 1 << 13


@pytest.mark.parametrize("table", TABLES, ids=lambda t: t.name)
@given(word=st.integers(0, 2**32 - 1))
def test_encode_inverts_decode(table, word):
    flags = ps.decode_bits(word, table)
    assert len(flags) == bin(word).count("1") and len(set(flags)) == len(flags)
    assert ps.encode_bits(flags, table) == word


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="does not fit in 32 bits"):
        ps.decode_bits(1 << 32, ps.USER)
    with pytest.raises(KeyError, match="USER status has no flag 'NOPE'"):
        ps.encode_bits(("NOPE",), ps.USER)
    with pytest.raises(ValueError, match="0..31"):
        ps.BitTable("X", {32: "TOO_HIGH"})
