"""PHINS NMEA emulator: UTM against real device output, signs on the wire, NavSamples round trip."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from acq.phins.nmea_codec import decode_sentence
from acq.phins.nmea_emulator import PhinsNmeaEmulator, nmea_burst, utm_from_latlon
from acq.phins.nmea_epoch import EpochAssembler
from acq.phins.nmea_framer import NmeaFramer
from acq.phins.nmea_table import STANDARD_BURST
from acq.samples import NavSamples
from tests.paths import TEST_DATA

DATA = TEST_DATA / "nmea"
LINES = (DATA / "phins_samples.txt").read_text().splitlines()
ROCK = LINES[21:34]
WITH_RATES = STANDARD_BURST[:-1] + ("PIXSE,HSATIT",) + STANDARD_BURST[-1:]


@pytest.mark.parametrize("positi, utmwgs, tol_m", [
    (LINES[23], LINES[25], 0.0015),  # Rock: one burst (printed to 1 mm)
    (LINES[10], LINES[12], 0.0015),  # pyat: same repeater second, same altitude
    (LINES[41], LINES[47], 0.005),  # WHOI unit tests: separate strings, maybe not the same instant
])
def test_utm_matches_the_phins_own_utmwgs(positi, utmwgs, tol_m):
    p, u = decode_sentence(positi).fields, decode_sentence(utmwgs).fields
    letter, zone, easting, northing = utm_from_latlon(p["lat_deg"], p["lon_deg"])
    assert (letter, zone) == (u["utm_zone_letter"], u["utm_zone"])
    assert easting == pytest.approx(u["utm_easting_m"], abs=tol_m)
    assert northing == pytest.approx(u["utm_northing_m"], abs=tol_m)


@pytest.mark.parametrize("lat", [-60.0, 0.0, 15.0, 45.0, 80.0])
def test_utm_on_a_central_meridian_is_the_scaled_meridian_arc(lat):
    # On the central meridian E = 500 km, N = k0 × ∫ a(1−e²)/(1−e² sin²φ)^1.5 dφ (+10 000 km south).
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    arc, _ = quad(lambda p: a * (1 - e2) / (1 - e2 * math.sin(p) ** 2) ** 1.5, 0.0, math.radians(lat),
                  epsabs=1e-6, epsrel=1e-14)
    letter, zone, easting, northing = utm_from_latlon(lat, 3.0)
    assert zone == 31 and easting == pytest.approx(500000.0, abs=1e-6)
    assert northing == pytest.approx(0.9996 * arc + (10_000_000.0 if lat < 0 else 0.0), abs=1e-4)


def test_the_rock_burst_re_encodes_from_its_decoded_epoch():
    assembler = EpochAssembler()
    (epoch,) = [e for line in ROCK for e in assembler.push(decode_sentence(line))]
    out = nmea_burst(epoch.fields).decode().splitlines()
    assert len(out) == 13
    for got, want in zip(out, ROCK, strict=True):
        if want.startswith("$PIXSE,HEAVE_"):  # "-0.000" signed zeros come back unsigned
            assert decode_sentence(got).fields["heave_m"] == decode_sentence(want).fields["heave_m"]
        else:
            assert got == want


def test_signs_on_the_wire_follow_the_iXblue_conventions():
    values = {"roll_rad": math.radians(3.0), "pitch_rad": math.radians(2.0),
              "heading_rad": math.radians(-10.0),
              "vel_ned_mps": [1.0, 2.0, 0.5], "lat_deg": -45.0, "lon_deg": -170.0, "depth_m": 100.0,
              "time_utc_s": 3723.5}
    lines = {ln.split(",")[0] + ("," + ln.split(",")[1] if ln.startswith("$PIXSE") else ""): ln
             for ln in nmea_burst(values).decode().splitlines()}
    assert lines["$HEHDT"].startswith("$HEHDT,350.000,T*")
    assert lines["$PIXSE,ATITUD"].startswith("$PIXSE,ATITUD,3.000,-2.000*")  # port up +, bow up → −
    assert lines["$PIXSE,SPEED_"].startswith("$PIXSE,SPEED_,2.000,1.000,-0.500*")  # east, north, up
    assert lines["$PIXSE,POSITI"].startswith("$PIXSE,POSITI,-45.00000000,190.00000000,-100.000*")
    assert lines["$PIXSE,TIME__"].startswith("$PIXSE,TIME__,010203.500000*")
    assert lines["$PIXSE,UTMWGS"].startswith("$PIXSE,UTMWGS,G,2,")


def test_missing_values_are_named():
    with pytest.raises(ValueError, match="no value for field 'latitude'"):
        nmea_burst({"roll_rad": 0.0, "pitch_rad": 0.0, "heading_rad": 0.0, "vel_ned_mps": [0, 0, 0]},
                   sentences=("PIXSE,POSITI",))
    with pytest.raises(ValueError, match="no value for field 'latitude_utm_zone'"):
        nmea_burst({"altitude_m": 0.0}, sentences=("PIXSE,UTMWGS",))
    with pytest.raises(ValueError, match="outside the UTM range"):
        utm_from_latlon(85.0, 0.0)
    with pytest.raises(ValueError, match="outside the UTM range"):
        nmea_burst({"lat_deg": 85.0, "lon_deg": 0.0, "altitude_m": 0.0}, sentences=("PIXSE,UTMWGS",))


def nav_samples(n: int, dt: float, seed: int = 2) -> NavSamples:
    rng = np.random.default_rng(seed)
    t = 100.0 + np.arange(n) * dt
    return NavSamples(
        t_s=t, utc_s=1.7e9 + 86390.0 + t, roll_rad=rng.normal(0, 0.2, n), pitch_rad=rng.normal(0, 0.2, n),
        heading_rad=rng.uniform(-4.0, 8.0, n), rates_b_radps=rng.normal(0, 0.2, (n, 3)),
        vel_ned_mps=rng.normal(0, 1.5, (n, 3)), accel_b_mps2=np.zeros((n, 3)),
        lat_deg=rng.uniform(-79.0, 83.0, n), lon_deg=rng.uniform(-180.0, 180.0, n),
        depth_m=rng.uniform(-5.0, 6000.0, n))


def test_emulator_bytes_decode_back_to_the_nav_samples_at_printed_precision():
    s = nav_samples(400, 0.01)  # 100 Hz samples, PHINS at 20 Hz
    emu = PhinsNmeaEmulator(s, rate_hz=20.0, sentences=WITH_RATES)
    framer, assembler, epochs = NmeaFramer(), EpochAssembler(), []
    for t in np.arange(100.0, 104.5, 0.013):
        for frame in framer.feed(emu.poll(t)):
            epochs += assembler.push(frame.message)
    assert framer.stats.skipped_bytes == 0 and len(epochs) == len(emu) == 80
    i = emu.indices
    np.testing.assert_allclose(s.t_s[i], 100.0 + np.arange(80) / 20.0, atol=1e-9)
    got = {k: np.array([e.fields[k] for e in epochs]) for k in epochs[0].fields if k != "sentences"}
    half_mdeg = math.radians(0.0005) * 1.0001
    np.testing.assert_allclose(got["roll_rad"], s.roll_rad[i], rtol=0, atol=half_mdeg)
    np.testing.assert_allclose(got["pitch_rad"], s.pitch_rad[i], rtol=0, atol=half_mdeg)
    dh = (got["heading_rad"] - s.heading_rad[i] + math.pi) % (2 * math.pi) - math.pi
    assert np.all(np.abs(dh) <= half_mdeg)
    assert np.all((got["heading_rad"] >= 0) & (got["heading_rad"] < 2 * math.pi))
    np.testing.assert_allclose(got["vel_ned_mps"], s.vel_ned_mps[i], rtol=0, atol=0.0005 + 1e-12)
    np.testing.assert_allclose(got["lat_deg"], s.lat_deg[i], rtol=0, atol=0.5e-8 + 1e-12)
    np.testing.assert_allclose(got["lon_deg"], s.lon_deg[i], rtol=0, atol=0.5e-8 + 1e-12)
    np.testing.assert_allclose(got["depth_m"], s.depth_m[i], rtol=0, atol=0.0005 + 1e-9)
    np.testing.assert_allclose(got["time_utc_s"], s.utc_s[i] % 86400.0, rtol=0, atol=0.5e-6 + 1e-9)
    np.testing.assert_allclose(got["rates_b_radps"], s.rates_b_radps[i], rtol=0, atol=half_mdeg)


def test_poll_releases_each_epoch_once_at_its_output_time():
    s = nav_samples(50, 0.1)
    emu = PhinsNmeaEmulator(s, rate_hz=10.0, latency_s=0.05)
    assert emu.poll(100.04) == b""
    first = emu.poll(100.05)
    assert first.count(b"$HEHDT") == 1 and emu.poll(100.05) == b""
    rest = emu.poll(1e9)
    assert rest.count(b"$HEHDT") == 49 and emu.poll(1e9) == b""
    assert emu.receive(b"$PIXSE,CONFIG*00\r\n", 101.0) is None  # listen-only
    again = PhinsNmeaEmulator(s, rate_hz=10.0, latency_s=0.05)
    assert again.poll(1e9) == first + rest


def test_output_rate_never_exceeds_the_sample_rate():
    emu = PhinsNmeaEmulator(nav_samples(11, 0.1), rate_hz=50.0)
    assert len(emu) == 11
    with pytest.raises(ValueError, match="rate_hz"):
        PhinsNmeaEmulator(nav_samples(3, 0.1), rate_hz=0.0)
