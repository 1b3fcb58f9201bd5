"""Kalman fusion of the pole IMU with the PHINS (issue 6 §2; report ch. 3; DESIGN.md §5.4–5.8).

Models: ``seed`` — the report's 9-state LTI filter with the measurement fixed
(:mod:`~fusion.filters.seed`); ``full`` (default) — flex, gravity, lever-arm, transport, pivot
and earth-rate terms with a zero-mean prior on the pole's displacement (:mod:`~fusion.filters.full`).

* offline: :func:`run_offline` (arrays in, :class:`FusionResult` out; forward filter and RTS
  smoother) and :func:`iter_offline` (chunks in, result chunks out, bounded memory with a
  fixed-lag smoother) — :mod:`~fusion.filters.engine`; the full model's flex prior identified
  from the first :data:`IDENTIFY_S` of data; with ``strapdown``, the Microstrain and head
  velocities blended with the GX3's strapdown velocity (:mod:`fusion.filters.strapdown`).

Each sensor where it is best (DESIGN.md §5.10, issue 15): the PHINS below ~0.1–0.2 Hz (its
velocity, through the lever arm: report eq. 2.4), the GX3's gyros for the pole's rotation
(the Δv filter's measurement, §5.4) and its accelerometers for the translation above the
crossover (the strapdown stage), the pole's flex in between (the displacement states, their
prior's amplitude identified from the gyros and gravity). bench/RESULTS.md ``motion``: at least
as good as every baseline in every band on the 14 simulated worlds, and under 0.6 × the best
one's total on 13 (on a rigid pole with a clean PHINS velocity the rigid-body formula is nearly
exact);
* live: :func:`make_filter` → :class:`~fusion.filters.live.LiveFilter`, ``step(sample)`` per GX3 sample.

Common pieces: :mod:`~fusion.filters.kalman` (predict, Joseph update, NIS, steady state,
fast recursion), :mod:`~fusion.filters.smoother` (RTS), :mod:`~fusion.filters.monitor`
(innovation monitoring, α/β adaptation, divergence), :mod:`~fusion.filters.result`.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np

from fusion.errors import FusionError
from fusion.filters.engine import EngineOptions, Pipeline
from fusion.filters.full import FullModel, FullOptions, identify_flex_tilt_rms
from fusion.filters.live import LiveFilter
from fusion.filters.monitor import MonitorOptions
from fusion.filters.result import RECORD_KEYS, FusionEvent, FusionResult
from fusion.filters.seed import SeedModel
from fusion.filters.strapdown import StrapdownOptions, VelocityBlend
from fusion.model.inputs import FusionInputs, Geometry
from fusion.model.noise import ImuNoise

__all__ = ["MODELS", "RECORD_KEYS", "EngineOptions", "FullOptions", "FusionEvent", "FusionResult", "LiveFilter",
           "MonitorOptions", "StrapdownOptions", "build_model", "iter_offline", "make_filter", "nominal_step",
           "run_offline"]

MODELS = ("full", "seed")
"""Selectable models; the first is the default."""

ITERATIONS = {"full": 3, "seed": 1}
"""Default forward passes offline: the full model is re-linearised at the previous pass's estimate."""

BLOCK = 16384
"""Samples the engine works on at a time (large arrays cost page faults; these stay in cache)."""

IDENTIFY_S = 120.0
"""Seconds of data the full model's flex prior is identified from (offline, :func:`iter_offline`)."""


def _blocks(chunks: Iterable[FusionInputs], size: int) -> Iterator[FusionInputs]:
    for chunk in chunks:
        yield from chunk.chunks(size)


def build_model(model: str, geometry: Geometry, noise: ImuNoise, dt: float, *, full_options: FullOptions | None = None,
                seed_p0: str = "prior"):
    """The ``model`` (one of :data:`MODELS`) for ``geometry``, ``noise`` and nominal GX3 step ``dt`` s."""
    if model == "full":
        return FullModel(geometry, noise, dt, full_options)
    if model == "seed":
        return SeedModel(geometry, noise, dt, p0=seed_p0)
    raise FusionError(f"unknown fusion model {model!r} (known: {', '.join(MODELS)})")


def nominal_step(t_s: np.ndarray) -> float:
    """Nominal GX3 step (s): the median sample interval of ``t_s`` (N,)."""
    if len(t_s) < 3:
        raise FusionError(f"need at least 3 GX3 samples to find their sample interval, got {len(t_s)}"
                          + (f" ({t_s[-1] - t_s[0]:.3f} s)" if len(t_s) > 1 else ""))
    return float(np.median(np.diff(t_s)))


def make_filter(model: str = "full", geometry: Geometry | None = None, noise: ImuNoise | None = None, *,
                dt: float = 0.01, options: EngineOptions | None = None, full_options: FullOptions | None = None
                ) -> LiveFilter:
    """A live filter (``step(sample)`` per GX3 sample); geometry and noise default to the packaged config."""
    model_obj = build_model(model, geometry or Geometry.from_config(), noise or ImuNoise.from_config(), dt,
                            full_options=full_options)
    return LiveFilter(model_obj, options)


def iter_offline(chunks: Iterable[FusionInputs], model: str = "full", geometry: Geometry | None = None,
                 noise: ImuNoise | None = None, *, smooth: bool = True, lag_s: float | None = 300.0,
                 iterations: int | None = None, dt: float | None = None, options: EngineOptions | None = None,
                 full_options: FullOptions | None = None, strapdown: StrapdownOptions | None = None
                 ) -> Iterator[FusionResult]:
    """Fuse consecutive input chunks, yielding result chunks as they are final.

    ``lag_s``: fixed-lag smoothing — a sample is emitted once at least ``lag_s`` of later data
    has been filtered (memory: a chunk, the lag and :data:`~fusion.filters.engine.EMIT_MIN`
    samples); None: exact RTS, everything held to the end. ``dt``: the
    nominal step (default: from the first chunk). Chunks of any size are worked through in
    blocks of :data:`BLOCK` samples, and results come in blocks too.

    full_options : None — the full model's defaults with the flex prior identified from the first
        :data:`IDENTIFY_S` (:func:`fusion.filters.full.identify_flex_tilt_rms`; held back before
        the filter starts, so the result does not depend on how the run is cut; the live filter,
        with no data ahead, keeps the configured 0.5°).
    strapdown : with the PHINS epoch rate, blend the Microstrain and head velocities with the
        GX3's strapdown velocity (:class:`fusion.filters.strapdown.VelocityBlend`: the PHINS below
        ~0.1–0.2 Hz, the GX3's accelerometers above; DESIGN.md §5.10) — a smoother of its own
        (fixed lag ``strapdown.lag_s`` more, exact when ``lag_s`` is None), so with ``smooth`` only.
    """
    if strapdown is not None and not smooth:
        raise FusionError("the strapdown velocity blend is a smoother: it needs smooth=True")
    geometry = geometry or Geometry.from_config()
    noise = noise or ImuNoise.from_config()
    blend = None if strapdown is None else VelocityBlend(
        geometry, noise, strapdown, exact=lag_s is None,
        dv_error_correlation_s=(full_options or FullOptions()).flex_correlation_s)
    pending: list[FusionInputs] = []  # input blocks whose results the pipeline still holds

    def blended(results: Iterable[FusionResult]) -> Iterator[FusionResult]:
        for res in results:
            if blend is None:
                yield res
                continue
            rows = FusionInputs.concatenate(pending) if len(pending) > 1 else pending[0]
            pending[:] = [rows.slice(len(res), len(rows))] if len(rows) > len(res) else []
            yield from blend.push(rows.slice(0, len(res)), res)

    pipeline = None
    identify = model == "full" and full_options is None
    early: list[FusionInputs] = []  # the first IDENTIFY_S of data, held for the identification

    def start(first: FusionInputs):
        nonlocal full_options
        step = dt if dt is not None else nominal_step(first.t_s)
        if identify:
            span = FusionInputs.concatenate(early) if len(early) > 1 else early[0]
            span = span.slice(0, int(np.searchsorted(span.t_s, span.t_s[0] + IDENTIFY_S)))
            full_options = FullOptions(flex_tilt_rms_rad=identify_flex_tilt_rms(span, geometry, noise))
        obj = build_model(model, geometry, noise, step, full_options=full_options)
        lag = None if lag_s is None or not smooth else max(1, int(round(lag_s / step)))
        return Pipeline(obj, smooth=smooth, iterations=iterations or ITERATIONS[model], lag=lag, options=options)

    def feed(chunk: FusionInputs) -> Iterator[FusionResult]:
        if blend is not None:
            pending.append(chunk)
        yield from blended(pipeline.push(chunk))

    for chunk in _blocks(chunks, BLOCK):
        if pipeline is None:
            early.append(chunk)
            if identify and early[-1].t_s[-1] - early[0].t_s[0] < IDENTIFY_S:
                continue
            pipeline = start(early[0])
            for held in early:
                yield from feed(held)
            early = []
            continue
        yield from feed(chunk)
    if pipeline is None and early:
        pipeline = start(early[0])
        for held in early:
            yield from feed(held)
    if pipeline is not None:
        yield from blended(pipeline.flush())
    if blend is not None:
        yield from blend.flush()


def run_offline(inputs: FusionInputs, model: str = "full", geometry: Geometry | None = None,
                noise: ImuNoise | None = None, *, smooth: bool = True, chunk: int = 65536,
                lag_s: float | None = None, iterations: int | None = None, options: EngineOptions | None = None,
                full_options: FullOptions | None = None, strapdown: StrapdownOptions | None = None) -> FusionResult:
    """Fuse a whole run held in memory: forward filter (and, with ``smooth``, the RTS smoother —
    exact unless ``lag_s`` is given); returns one :class:`FusionResult`.

    strapdown : with the PHINS epoch rate, also blend the Microstrain and head velocities with the
        GX3's strapdown velocity (:mod:`fusion.filters.strapdown`: the PHINS below ~0.1–0.2 Hz, the GX3's
        accelerometers above; DESIGN.md §5.10) — a smoother, so offline and with ``smooth`` only.
    """
    if len(inputs) < 3:
        raise FusionError(f"need at least 3 samples to fuse, got {len(inputs)}")
    parts = list(iter_offline(inputs.chunks(chunk), model, geometry, noise, smooth=smooth, lag_s=lag_s,
                              iterations=iterations, dt=nominal_step(inputs.t_s), options=options,
                              full_options=full_options, strapdown=strapdown))
    return FusionResult.concatenate(parts)
