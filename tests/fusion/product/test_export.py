"""Current exports: CF/xarray round trip through NetCDF (scipy engine), ENU conversion, CSV,
window-by-window writers — against hand-made closed-form cases."""

import numpy as np
import pytest
import xarray as xr

from fusion.errors import FusionError
from fusion.product.current import CurrentResult, bin_average
from fusion.product.export import (
    CSV_COLUMNS,
    CurrentCsvWriter,
    NetcdfWindowWriter,
    current_dataset,
    ned_to_enu,
    write_current_csv,
    write_netcdf,
)
from fusion.product.quality import FLAG_MASKS, FLAG_MEANINGS

UTC0 = 1_720_000_000.0  # 2024-07-03T09:46:40Z
FS = 16.0


def make_current(t, c, sigma=(0.01, 0.02, 0.03), adv_noise=0.005):
    sig = np.tile(np.asarray(sigma, float), (len(t), 1))
    head = np.tile([1.0, 0.5, -0.25], (len(t), 1))  # N, E, D
    return CurrentResult(t, c, sig, head, bin_average(t, c, sig, adv_noise, 1.0),
                         bin_average(t, c, sig, adv_noise, 60.0))


@pytest.fixture
def ramp():
    """120 s at 16 Hz: north 0.1 m/s, east rising 1 mm/s per s, down 0.05 m/s (so up −0.05)."""
    t = np.arange(int(120 * FS)) / FS
    c = np.stack([np.full_like(t, 0.1), 1e-3 * t, np.full_like(t, 0.05)], axis=1)
    flags = np.zeros(len(t), np.int8)
    flags[5] = 1
    flags[1000] = 4 | 16
    return t, c, flags


def test_ned_to_enu_closed_form():
    np.testing.assert_array_equal(ned_to_enu(np.array([1.0, 2.0, 3.0])), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(ned_to_enu(np.array([[1.0, 2.0, 3.0]]), sign=False), [[2.0, 1.0, 3.0]])


def test_netcdf_round_trip_values_units_names_and_enu_signs(tmp_path, ramp):
    t, c, flags = ramp
    cur = make_current(t, c)
    ds = current_dataset(cur, flags, {"model": "full", "config": {"pivot_m": [0, 0, 0]}}, utc_offset_s=UTC0)
    back = xr.open_dataset(write_netcdf(tmp_path / "c.nc", ds))
    # ENU: east = NED[1], north = NED[0], up = −NED[2]; 1σ keep their sign.
    np.testing.assert_allclose(back.eastward_sea_water_velocity.values, 1e-3 * t)
    np.testing.assert_allclose(back.northward_sea_water_velocity.values, 0.1)
    np.testing.assert_allclose(back.upward_sea_water_velocity.values, -0.05)
    np.testing.assert_allclose(back.eastward_sea_water_velocity_standard_error.values, 0.02)
    np.testing.assert_allclose(back.northward_sea_water_velocity_standard_error.values, 0.01)
    np.testing.assert_allclose(back.upward_sea_water_velocity_standard_error.values, 0.03)
    for axis in ("eastward", "northward", "upward"):
        var = back[f"{axis}_sea_water_velocity"]
        assert var.attrs["standard_name"] == f"{axis}_sea_water_velocity"
        assert var.attrs["units"] == "m s-1"
        assert back[f"{axis}_sea_water_velocity_standard_error"].attrs["standard_name"] == \
            f"{axis}_sea_water_velocity standard_error"
    # dolfyn layout: vel (dir, time), dir = E, N, U — the same numbers.
    assert back.vel.dims == ("dir", "time") and back.dir.values.tolist() == ["E", "N", "U"]
    np.testing.assert_allclose(back.vel.sel(dir="U").values, -0.05)
    np.testing.assert_allclose(back.vel_head.sel(dir="E").values, 0.5)
    np.testing.assert_allclose(back.vel_head.sel(dir="U").values, 0.25)
    # time: CF seconds since 1970 in the file, UTC datetimes after decoding.
    raw = xr.open_dataset(tmp_path / "c.nc", decode_times=False)
    assert raw.time.attrs["units"] == "seconds since 1970-01-01" and raw.time.dtype == np.float64
    np.testing.assert_allclose(raw.time.values, UTC0 + t, rtol=0, atol=1e-6)
    raw.close()
    assert back.time.values[0] == np.datetime64("2024-07-03T09:46:40")
    assert abs(back.time.values[1] - np.datetime64("2024-07-03T09:46:40.0625")) < np.timedelta64(1, "us")
    np.testing.assert_allclose(back.t_s.values, t)
    # flags
    np.testing.assert_array_equal(back.qc_flag.values, flags)
    assert back.qc_flag.attrs["flag_masks"].tolist() == list(FLAG_MASKS)
    assert back.qc_flag.attrs["flag_meanings"].split() == list(FLAG_MEANINGS)
    # global attributes
    assert back.attrs["Conventions"] == "CF-1.8" and back.attrs["source"].startswith("polecal ")
    assert back.attrs["model"] == "full" and "pivot_m" in back.attrs["config"]
    assert back.attrs["fs"] == pytest.approx(FS) and back.attrs["coord_sys"] == "earth"
    back.close()


def test_netcdf_averages_closed_form(tmp_path, ramp):
    t, c, flags = ramp
    back = xr.open_dataset(write_netcdf(tmp_path / "c.nc", current_dataset(make_current(t, c), flags,
                                                                           utc_offset_s=UTC0)))
    # 1 min bins [0, 60) and [60, 120): east mean = 1e-3 × mean time = 1e-3 × (29.96875, 89.96875) s.
    np.testing.assert_array_equal(back.time_1min.values, np.array(["2024-07-03T09:47:10", "2024-07-03T09:48:10"],
                                                                  dtype="datetime64[ns]"))
    np.testing.assert_allclose(back.vel_1min.sel(dir="E").values, 1e-3 * (np.arange(2) * 60 + 30 - 1 / 32))
    np.testing.assert_allclose(back.vel_1min.sel(dir="U").values, -0.05)
    np.testing.assert_allclose(back.vel_std_1min.sel(dir="E").values, 1e-3 * np.std(t[:960], ddof=1))
    assert back.count_1min.values.tolist() == [960, 960]
    assert back.flagged_count_1min.values.tolist() == [1, 1]
    # 1σ of a mean: ADV noise over n, head error over n_eff = T / 2 s (fusion.product.current), east component.
    np.testing.assert_allclose(back.vel_sigma_1min.sel(dir="E").values, np.sqrt(0.005**2 / 960 + 0.02**2 / 30))
    bounds = back.time_1s_bnds.values[0]
    np.testing.assert_array_equal(bounds, np.array(["2024-07-03T09:46:40", "2024-07-03T09:46:41"],
                                                   dtype="datetime64[ns]"))
    assert back.vel_1min.attrs["cell_methods"] == "time_1min: mean"
    back.close()


def test_csv_header_values_and_append_without_second_header(tmp_path, ramp):
    t, c, flags = ramp
    cur = make_current(t, c)
    path = tmp_path / "c.csv"
    write_current_csv(path, cur, flags, utc_offset_s=UTC0)
    write_current_csv(path, cur, flags, utc_offset_s=UTC0 + 120.0)
    lines = path.read_text().splitlines()
    header = [line for line in lines if not line[0].isdigit()]
    assert len(header) == 3 and header[0].startswith("#") and "up = -down" in header[0]
    assert header[2].split(",") == [f"{n} [{u}]" for n, u in CSV_COLUMNS]
    assert "east_mps [m/s]" in header[2] and "time_utc_s [s since 1970-01-01 UTC]" in header[2]
    data = np.loadtxt(path, delimiter=",", comments="#", skiprows=3)
    assert data.shape == (2 * len(t), len(CSV_COLUMNS))
    np.testing.assert_allclose(data[: len(t), 0], UTC0 + t)
    np.testing.assert_allclose(data[len(t):, 0], UTC0 + 120.0 + t)
    np.testing.assert_allclose(data[: len(t), 2:5], np.stack([1e-3 * t, np.full_like(t, 0.1),
                                                              np.full_like(t, -0.05)], axis=1), rtol=1e-5)
    np.testing.assert_allclose(data[0, 5:8], [0.02, 0.01, 0.03])
    np.testing.assert_array_equal(data[: len(t), 8], flags)


def test_window_writers_match_the_whole_run(tmp_path, ramp):
    t, c, flags = ramp
    whole = make_current(t, c)
    cut = 1500  # 93.75 s: inside the second minute and not on a second either
    parts = [(make_current(t[s], c[s]), flags[s]) for s in (slice(0, cut), slice(cut, None))]
    with NetcdfWindowWriter(tmp_path / "dive", {"model": "full"}, utc_offset_s=UTC0) as nc, \
            CurrentCsvWriter(tmp_path / "dive.csv", utc_offset_s=UTC0) as csv:
        for cur, f in parts:
            nc.append(cur, f)
            csv.append(cur, f)
    summary = xr.open_dataset(tmp_path / "dive.nc")
    ref = current_dataset(whole, flags, utc_offset_s=UTC0)
    for tag in ("1s", "1min"):
        np.testing.assert_allclose(summary[f"vel_{tag}"].values, ref[f"vel_{tag}"].values, rtol=1e-12, atol=1e-15)
        # exact up to round-off (a constant component's spread is ~1e-9 of round-off in either)
        np.testing.assert_allclose(summary[f"vel_std_{tag}"].values, ref[f"vel_std_{tag}"].values, rtol=1e-9,
                                   atol=1e-8)
        np.testing.assert_array_equal(summary[f"count_{tag}"].values, ref[f"count_{tag}"].values)
        np.testing.assert_array_equal(summary[f"flagged_count_{tag}"].values, ref[f"flagged_count_{tag}"].values)
        np.testing.assert_array_equal(summary[f"time_{tag}"].values, ref[f"time_{tag}"].values)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dive.csv", "dive.nc"]  # one NetCDF file
    samples = summary  # the samples of both windows, appended along the unlimited time dimension
    assert samples.encoding["unlimited_dims"] == {"time"}
    np.testing.assert_allclose(samples.vel.values, ref.vel.values)
    np.testing.assert_allclose(samples.t_s.values, t)
    np.testing.assert_array_equal(samples.qc_flag.values, flags)
    assert abs(samples.time.values - ref.time.values).max() < np.timedelta64(1, "us")
    data = np.loadtxt(tmp_path / "dive.csv", delimiter=",", skiprows=3)
    np.testing.assert_allclose(data[:, 1], t)
    summary.close()


def test_bad_flags_and_paths_are_refused(tmp_path, ramp):
    t, c, flags = ramp
    cur = make_current(t, c)
    with pytest.raises(FusionError, match="flags must be integers of shape"):
        current_dataset(cur, flags[:-1])
    with pytest.raises(FusionError, match="flags must be integers"):
        current_dataset(cur, flags.astype(float))
    with pytest.raises(FusionError, match="cannot write NetCDF file"):
        write_netcdf(tmp_path / "missing" / "c.nc", current_dataset(cur, flags))
    with pytest.raises(FusionError, match="cannot open CSV file"):
        write_current_csv(tmp_path / "missing" / "c.csv", cur, flags)
