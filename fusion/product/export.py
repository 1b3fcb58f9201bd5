"""Exports of the current product: CF-1.8 xarray/NetCDF and CSV (issue 8 §2).

API (for ``polecal fuse``)::

    offset = utc_offset(nav)                                   # UTC = t_s + offset
    ds = current_dataset(cur, flags, attrs, utc_offset_s=offset)   # one window → xarray.Dataset
    write_netcdf("window.nc", ds)                                  # scipy engine (NetCDF3 64-bit)

    with CurrentCsvWriter("dive.csv", utc_offset_s=offset) as csv:     # appendable, window by window
        csv.append(cur, flags)
    with NetcdfWindowWriter("dive", attrs, utc_offset_s=offset) as nc: # bounded memory, one file dive.nc
        nc.append(cur, flags)           # appends the samples along the unlimited time dimension
                                        # close() adds the 1 s and 1 min averages of the whole log
    xr.open_dataset("dive.nc")                                     # reading it back: samples and averages

Frames: polecal works in NED; CF names are east/north/*up*, so
``eastward = ned[:, 1]``, ``northward = ned[:, 0]``, ``upward = −ned[:, 2]`` (uncertainties and
spreads keep their sign). dolfyn's layout is provided too: ``vel`` (dir, time) with ``dir`` =
``E, N, U`` (earth, ENU) — the same numbers as the three CF variables.

Variables of :func:`current_dataset` (dims in brackets):

* ``time`` [time] — the ADV sample times, UTC (float64 CF ``seconds since 1970-01-01`` in the
  file, resolution ≈ 0.2 µs at today's epoch; datetime64[ns] in memory); ``t_s`` [time] the
  PHINS-clock time they came from.
* ``eastward_sea_water_velocity``, ``northward_…``, ``upward_…`` [time] m/s, and their 1σ
  ``…_standard_error``; ``vel``, ``vel_sigma`` and the head velocity ``vel_head`` [dir, time]
  (ENU, m/s); ``qc_flag`` [time] int8 with ``flag_masks``/``flag_meanings``
  (:data:`fusion.product.quality.FLAG_MASKS`).
* ``time_1s`` / ``time_1min`` — bin centres of the 1 s and 1 min averages, each with
  ``time_*_bnds``, ``vel_1s``/``vel_1min`` (dir, time_*) means, ``vel_sigma_*`` (uncertainty of
  the mean), ``vel_std_*`` (spread: turbulence + noise), ``count_*`` and ``flagged_count_*``
  (samples with any flag) — the averages are those of :mod:`fusion.product.current` (all valid samples).

NetCDF: :func:`write_netcdf` writes one dataset with the scipy engine (NetCDF3 64-bit offset: no
unsigned or 64-bit integers — flags are int8, counts int32 — no groups, no compression).
Streaming: :class:`NetcdfWindowWriter` writes one NetCDF-4 file (the netCDF4 library) whose
``time`` dimension is unlimited: each window's samples are appended to it as they come, and the
1 s and 1 min averages of the whole log are added on close, so ``xarray.open_dataset(path)``
(or dolfyn's reader) gives the whole dive. It holds only the averages in memory — 12 h are
43 200 one-second bins, a few MB. Bins cut by a window boundary are merged exactly for mean,
spread and count; the uncertainty of a merged bin combines the parts as independent (exact for
the ADV noise, slightly optimistic for the correlated head-velocity error).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np
import xarray as xr

from acq.samples import NavSamples
from fusion.errors import FusionError
from fusion.product.current import BinAverage, CurrentResult
from fusion.product.quality import FLAG_MASKS, FLAG_MEANINGS

__all__ = ["CSV_COLUMNS", "CurrentCsvWriter", "NetcdfWindowWriter", "TIME_UNITS", "current_dataset", "ned_to_enu",
           "utc_offset", "write_current_csv", "write_netcdf"]

TIME_UNITS = "seconds since 1970-01-01"
"""CF time units of every time coordinate (UTC; CF's default time zone)."""

CSV_COLUMNS = (("time_utc_s", "s since 1970-01-01 UTC"), ("t_s", "s on the PHINS clock"),
               ("east_mps", "m/s"), ("north_mps", "m/s"), ("up_mps", "m/s"),
               ("sigma_east_mps", "m/s"), ("sigma_north_mps", "m/s"), ("sigma_up_mps", "m/s"), ("qc_flag", "bits"))
"""CSV columns (name, unit) of :class:`CurrentCsvWriter`."""

_COMPONENTS = (("eastward", "E"), ("northward", "N"), ("upward", "U"))


def ned_to_enu(ned: np.ndarray, *, sign: bool = True) -> np.ndarray:
    """(…, 3) NED → ENU: (N, E, D) → (E, N, −D); ``sign=False`` for magnitudes (1σ, spreads)."""
    v = np.asarray(ned, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2] if sign else v[..., 2]], axis=-1)


def utc_offset(nav: NavSamples) -> float:
    """UTC (s since the Unix epoch) at ``t_s = 0``: the median of ``utc_s − t_s`` of the INS epochs."""
    if len(nav.t_s) == 0:
        raise FusionError("no navigation epochs to take the UTC offset from")
    return float(np.median(np.asarray(nav.utc_s, dtype=float) - np.asarray(nav.t_s, dtype=float)))


def _datetime(t_s: np.ndarray, offset_s: float) -> np.ndarray:
    """datetime64[ns] of UTC ``offset_s + t_s`` (summed in integer ns, so no float rounding at 1.7e9 s)."""
    ns = np.round(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64) + np.int64(round(offset_s * 1e9))
    return ns.view("datetime64[ns]")


_TIME_ENCODING = {"units": TIME_UNITS, "calendar": "standard", "dtype": "float64", "_FillValue": None}


def _time_coord(dims: tuple[str, ...], t_s: np.ndarray, offset_s: float, attrs: dict) -> xr.Variable:
    """A UTC time variable of ``t_s + offset_s``: datetime64 in memory, float64 CF seconds in the file."""
    var = xr.Variable(dims, _datetime(t_s, offset_s), attrs)
    var.encoding = dict(_TIME_ENCODING)
    return var


def _check(current: CurrentResult, flags: np.ndarray | None) -> np.ndarray:
    m = len(current.t_s)
    if flags is None:
        return np.zeros(m, np.int8)
    f = np.asarray(flags)
    if f.shape != (m,) or not np.issubdtype(f.dtype, np.integer):
        raise FusionError(f"flags must be integers of shape ({m},) like the current samples, got {f.dtype} {f.shape}")
    return f.astype(np.int8)


def _vel_attrs(long_name: str, **more) -> dict:
    return {"long_name": f"{long_name}; components east, north, up (dir)", "units": "m s-1", **more}


def _average_vars(avg: BinAverage, flagged: np.ndarray, utc_offset_s: float, tag: str) -> dict[str, xr.Variable]:
    dim = f"time_{tag}"
    time = _time_coord((dim,), avg.t_s, utc_offset_s, {"standard_name": "time", "axis": "T", "bounds": f"{dim}_bnds",
                                     "long_name": f"centre of the {tag} averaging bin, UTC"})
    half = 0.5 * avg.width_s
    bnds = _time_coord((dim, "nv"), np.stack([avg.t_s - half, avg.t_s + half], axis=1), utc_offset_s, {})
    cell = f"{dim}: mean"
    return {
        dim: time,
        f"{dim}_bnds": bnds,
        f"vel_{tag}": xr.Variable(("dir", dim), ned_to_enu(avg.mean_mps).T,
                                  _vel_attrs(f"sea water velocity, {tag} mean", cell_methods=cell)),
        f"vel_sigma_{tag}": xr.Variable(("dir", dim), ned_to_enu(avg.sigma_mps, sign=False).T,
                                        _vel_attrs(f"1-sigma uncertainty of the {tag} mean velocity")),
        f"vel_std_{tag}": xr.Variable(("dir", dim), ned_to_enu(avg.std_mps, sign=False).T,
                                      _vel_attrs(f"sample standard deviation within the {tag} bin "
                                                 "(turbulence and noise)", cell_methods=f"{dim}: standard_deviation")),
        f"count_{tag}": xr.Variable((dim,), np.asarray(avg.count, dtype=np.int32),
                                    {"long_name": f"ADV samples in the {tag} bin", "units": "1"}),
        f"flagged_count_{tag}": xr.Variable((dim,), np.asarray(flagged, dtype=np.int32),
                                            {"long_name": f"ADV samples in the {tag} bin with any qc_flag bit set",
                                             "units": "1"}),
    }


def _flagged_per_bin(current: CurrentResult, flags: np.ndarray, avg: BinAverage) -> np.ndarray:
    """Averaged (finite) samples with a flag in each bin of ``avg`` (bins ``floor(t / width)`` as in
    fusion.product.current)."""
    bins = np.round(avg.t_s / avg.width_s - 0.5).astype(np.int64)
    k = np.floor(current.t_s / avg.width_s).astype(np.int64)
    idx = np.searchsorted(bins, k)
    valid = np.all(np.isfinite(current.current_ned_mps), axis=1)
    ok = (idx < len(bins)) & (flags != 0) & valid
    ok[ok] &= bins[idx[ok]] == k[ok]
    return np.bincount(idx[ok], minlength=len(bins))


def _version() -> str:
    """polecal's version from the package metadata (fusion must not import the application layer)."""
    try:
        return metadata.version("polecal")
    except metadata.PackageNotFoundError:
        return "unknown"


def _global_attrs(attrs: dict | None) -> dict:
    out = {"Conventions": "CF-1.8", "title": "Ocean current from an AUV-mounted ADV with pole-motion correction",
           "source": f"polecal {_version()}", "featureType": "timeSeries",
           "comment": "velocities are earth-frame east/north/up (polecal's NED converted: up = -down)",
           "coord_sys": "earth"}
    for key, value in (attrs or {}).items():
        out[key] = value if isinstance(value, (str, int, float, np.number, np.ndarray)) else str(value)
    return out


def _sample_vars(current: CurrentResult, flags: np.ndarray, utc_offset_s: float) -> dict[str, xr.Variable]:
    enu = ned_to_enu(current.current_ned_mps)
    sig = ned_to_enu(current.sigma_current_ned_mps, sign=False)
    out: dict[str, xr.Variable] = {
        "time": _time_coord(("time",), current.t_s, utc_offset_s,
                            {"standard_name": "time", "axis": "T", "long_name": "time of the ADV sample, UTC"}),
        "t_s": xr.Variable(("time",), np.asarray(current.t_s, dtype=float),
                           {"long_name": "ADV sample time on the PHINS clock (any epoch)", "units": "s"}),
    }
    for axis, (name, _) in enumerate(_COMPONENTS):
        std = f"{name}_sea_water_velocity"
        out[std] = xr.Variable(("time",), enu[:, axis],
                               {"standard_name": std, "long_name": f"{name} sea water velocity (motion corrected)",
                                "units": "m s-1", "ancillary_variables": f"{std}_standard_error qc_flag"})
        out[f"{std}_standard_error"] = xr.Variable(("time",), sig[:, axis],
                                                   {"standard_name": f"{std} standard_error",
                                                    "long_name": f"1-sigma uncertainty of {name} velocity",
                                                    "units": "m s-1"})
    out["vel"] = xr.Variable(("dir", "time"), enu.T, _vel_attrs("sea water velocity (dolfyn layout, motion corrected)"))
    out["vel_sigma"] = xr.Variable(("dir", "time"), sig.T, _vel_attrs("1-sigma uncertainty of vel"))
    out["vel_head"] = xr.Variable(("dir", "time"), ned_to_enu(current.v_adv_ned_mps).T,
                                  _vel_attrs("velocity over ground of the ADV sample volume (head motion removed)"))
    out["qc_flag"] = xr.Variable(("time",), flags,
                                 {"standard_name": "status_flag", "long_name": "current quality flags (bit mask)",
                                  "flag_masks": np.array(FLAG_MASKS, dtype=np.int8),
                                  "flag_meanings": " ".join(FLAG_MEANINGS)})
    return out


def _with_dir(ds: xr.Dataset) -> xr.Dataset:
    return ds.assign_coords(dir=("dir", np.array([c for _, c in _COMPONENTS]),
                                 {"long_name": "velocity component: E east, N north, U up"}))


def current_dataset(current: CurrentResult, flags: np.ndarray | None = None, attrs: dict | None = None, *,
                    utc_offset_s: float = 0.0, averages: bool = True) -> xr.Dataset:
    """CF-1.8 dataset (module docstring) of one window's current.

    current : per-sample current and its averages (NED, m/s). flags : (M,) integer quality flags
    aligned with ``current.t_s`` (:func:`fusion.product.quality.quality_flags`; default all 0).
    attrs : extra global attributes (e.g. ``model``, ``config``: non-scalars are written as str).
    utc_offset_s : UTC at ``t_s = 0`` (:func:`utc_offset`). averages : include the 1 s and 1 min
    averages (False: per-sample variables only, which concatenate along ``time``).
    """
    f = _check(current, flags)
    if not math.isfinite(utc_offset_s):
        raise FusionError(f"utc_offset_s must be finite, got {utc_offset_s!r}")
    variables = _sample_vars(current, f, utc_offset_s)
    for avg, tag in ((current.avg_1s, "1s"), (current.avg_1min, "1min")) if averages else ():
        variables.update(_average_vars(avg, _flagged_per_bin(current, f, avg), utc_offset_s, tag))
    ds = xr.Dataset(variables, attrs=_global_attrs(attrs))
    if len(current.t_s) >= 2:
        ds.attrs.setdefault("fs", float(1.0 / np.median(np.diff(current.t_s))))  # dolfyn's sample-rate attribute
    return _with_dir(ds).set_coords(["t_s"])


def write_netcdf(path: str | Path, dataset: xr.Dataset) -> Path:
    """Write ``dataset`` to ``path`` with xarray's scipy engine (NetCDF3 64-bit offset); returns the path."""
    path = Path(path)
    try:
        dataset.to_netcdf(path, engine="scipy", format="NETCDF3_64BIT")
    except (OSError, ValueError, TypeError) as exc:
        raise FusionError(f"cannot write NetCDF file {path}: {exc}") from exc
    return path


class CurrentCsvWriter:
    """Appendable CSV of the per-sample current (:data:`CSV_COLUMNS`): ``#`` comment lines naming
    the frame and the flag bits, one header row ``name [unit]``, then one row per ADV sample.
    An existing non-empty file is appended to without a second header; a context manager."""

    def __init__(self, path: str | Path, *, utc_offset_s: float = 0.0):
        self.path = Path(path)
        self.utc_offset_s = float(utc_offset_s)
        fresh = not self.path.exists() or self.path.stat().st_size == 0
        try:
            self._file = self.path.open("a", encoding="utf-8", newline="")
        except OSError as exc:
            raise FusionError(f"cannot open CSV file {self.path}: {exc}") from exc
        if fresh:
            bits = ", ".join(f"{m} {n}" for m, n in zip(FLAG_MASKS, FLAG_MEANINGS, strict=True))
            self._file.write("# polecal current, earth frame east/north/up (up = -down of polecal's NED); "
                             "nan where there is no fusion (qc_flag 8)\n"
                             f"# qc_flag bits: {bits}\n"
                             + ",".join(f"{name} [{unit}]" for name, unit in CSV_COLUMNS) + "\n")

    def append(self, current: CurrentResult, flags: np.ndarray | None = None) -> None:
        """Add the rows of one window (``flags`` aligned with ``current.t_s``; default 0)."""
        f = _check(current, flags)
        t = np.asarray(current.t_s, dtype=float)
        block = np.column_stack([t + self.utc_offset_s, t, ned_to_enu(current.current_ned_mps),
                                 ned_to_enu(current.sigma_current_ned_mps, sign=False)])
        np.savetxt(self._file, np.column_stack([block, f]), delimiter=",",
                   fmt=["%.6f", "%.6f"] + ["%.6g"] * 6 + ["%d"])
        self._file.flush()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> CurrentCsvWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_current_csv(path: str | Path, current: CurrentResult, flags: np.ndarray | None = None, *,
                      utc_offset_s: float = 0.0) -> Path:
    """Write (or append to) the CSV at ``path`` (:class:`CurrentCsvWriter`); returns the path."""
    with CurrentCsvWriter(path, utc_offset_s=utc_offset_s) as writer:
        writer.append(current, flags)
    return Path(path)


@dataclass
class _BinSums:
    """Per-window rows of one averaging width: bin key, n, n·mean, (n − 1)·std², n²σ², flagged."""

    width_s: float
    parts: list[np.ndarray]

    def add(self, avg: BinAverage, flagged: np.ndarray) -> None:
        n = np.asarray(avg.count, dtype=float)[:, None]
        m2 = np.maximum(n - 1.0, 0.0) * avg.std_mps**2
        key = np.round(avg.t_s / avg.width_s - 0.5)[:, None]
        self.parts.append(np.hstack([key, n, n * avg.mean_mps, m2, n**2 * avg.sigma_mps**2,
                                     np.asarray(flagged, float)[:, None]]))

    def merged(self) -> tuple[BinAverage, np.ndarray]:
        """The parts merged per bin: exact mean, count and spread (Chan et al.'s pooled sums of squares)."""
        rows = np.vstack(self.parts) if self.parts else np.zeros((0, 12))
        rows = rows[np.argsort(rows[:, 0], kind="stable")]
        keys, start, inverse = np.unique(rows[:, 0], return_index=True, return_inverse=True)
        if not len(rows):
            empty = np.zeros((0, 3))
            return BinAverage(self.width_s, np.zeros(0), empty, empty, empty, np.zeros(0, np.int64)), np.zeros(0, int)
        tot = np.add.reduceat(rows, start, axis=0)
        n_i = rows[:, 1:2]
        mean_i = rows[:, 2:5] / n_i
        n = tot[:, 1:2]
        mean = tot[:, 2:5] / n
        m2 = np.add.reduceat(rows[:, 5:8] + n_i * (mean_i - mean[inverse]) ** 2, start, axis=0)
        avg = BinAverage(self.width_s, (keys + 0.5) * self.width_s, mean, np.sqrt(tot[:, 8:11]) / n,
                         np.sqrt(m2 / np.maximum(n - 1.0, 1.0)), tot[:, 1].astype(np.int64))
        return avg, tot[:, 11].astype(np.int64)


class NetcdfWindowWriter:
    """Window-by-window NetCDF in one file (module docstring, "Streaming"): ``<stem>.nc``, NetCDF-4.

    ``append`` adds one window's per-sample variables of :func:`current_dataset` along the
    unlimited ``time`` dimension (the first call creates the file) and keeps the window's
    averages; ``close`` adds the merged 1 s and 1 min averages of all windows. Memory: one
    window of samples and the averages, whatever the log's length.
    """

    def __init__(self, stem: str | Path, attrs: dict | None = None, *, utc_offset_s: float = 0.0):
        self.stem = Path(stem)
        self.path = self.stem.with_name(f"{self.stem.name}.nc")
        self.attrs = dict(attrs or {})
        self.utc_offset_s = float(utc_offset_s)
        self.samples = 0
        self._sums = {"1s": _BinSums(1.0, []), "1min": _BinSums(60.0, [])}

    def append(self, current: CurrentResult, flags: np.ndarray | None = None) -> Path:
        """Add one window's samples to the file; returns its path."""
        f = _check(current, flags)
        ds = current_dataset(current, f, self.attrs, utc_offset_s=self.utc_offset_s, averages=False)
        try:
            if self.samples == 0:
                ds.to_netcdf(self.path, engine="netcdf4", format="NETCDF4", unlimited_dims=["time"])
            else:
                _append_along_time(self.path, ds, self.samples)
        except (OSError, ValueError, TypeError, RuntimeError) as exc:
            raise FusionError(f"cannot write NetCDF file {self.path}: {exc}") from exc
        self.samples += len(current.t_s)
        for avg, tag in ((current.avg_1s, "1s"), (current.avg_1min, "1min")):
            self._sums[tag].add(avg, _flagged_per_bin(current, f, avg))
        return self.path

    def close(self) -> Path:
        """Add the 1 s and 1 min averages to the file (created if no window came); returns its path."""
        variables: dict[str, xr.Variable] = {}
        for tag, sums in self._sums.items():
            avg, flagged = sums.merged()
            variables.update(_average_vars(avg, flagged, self.utc_offset_s, tag))
        ds = _with_dir(xr.Dataset(variables, attrs=_global_attrs(self.attrs)))
        try:
            ds.to_netcdf(self.path, mode="a" if self.samples else "w", engine="netcdf4", format="NETCDF4")
        except (OSError, ValueError, TypeError, RuntimeError) as exc:
            raise FusionError(f"cannot write NetCDF file {self.path}: {exc}") from exc
        return self.path

    def __enter__(self) -> NetcdfWindowWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _append_along_time(path: Path, ds: xr.Dataset, start: int) -> None:
    """Write the variables of ``ds`` that run along ``time`` into the file at ``path`` from index
    ``start`` on, encoded as xarray encodes them (CF times, fill values)."""
    import netCDF4
    from xarray import conventions

    variables, _ = conventions.cf_encoder(*conventions.encode_dataset_coordinates(ds))
    with netCDF4.Dataset(path, "a") as nc:
        for name, var in variables.items():
            if "time" not in var.dims:
                continue
            index = tuple(slice(start, start + var.shape[i]) if d == "time" else slice(None)
                          for i, d in enumerate(var.dims))
            nc.variables[name].set_auto_maskandscale(False)
            nc.variables[name][index] = var.values
