"""Many logs at once on Dask distributed: ``polecal fuse LOG … --out-dir DIR`` and
``polecal align fine LOG … --json-dir DIR`` (issue 17, "Campaign").

Each log is one task: the same streaming fusion (or fine alignment) that a one-log run does, on
one worker, so a worker needs the memory of one single run whatever the number of logs, and no
data comes back to the client but a summary row. A fuse task reads and writes in two child
processes beside its worker, as a one-log run does, when the worker may start processes and its
machine has two CPUs for each task that can run there at once (:func:`reads_and_writes_beside`):
with more cores than workers, each worker then keeps a second core busy; otherwise it runs in the
worker's process alone, and the tasks together keep the cores busy. The tasks run on an embedded
:class:`distributed.LocalCluster` (``--workers N`` processes of one thread each; default: the
number of CPUs, at most the number of logs; they are not daemonic, so that a task may start its
reader and writer) or on a cluster the user already runs (``--scheduler ADDRESS``, e.g.
``tcp://10.0.0.5:8786``; its workers must see the logs and the output directory at the same paths
and have polecal installed; the cluster is left running; ``dask worker`` starts daemonic workers,
whose tasks run in one process unless ``DASK_DISTRIBUTED__WORKER__DAEMON=False`` is set for them).

Outputs, named after each log's file name without ``.mcap`` (``STEM``):

=================  ===============================  =======================================
command            option                           written
=================  ===============================  =======================================
``fuse``           ``--out-dir DIR``                ``DIR/STEM.mcap`` (the fused log)
``fuse``           ``--csv``                        ``DIR/STEM.csv`` (motion per GX3 sample)
``fuse``           ``--current-csv``                ``DIR/STEM.current.csv``
``fuse``           ``--netcdf``                     ``DIR/STEM.nc`` (one NetCDF-4 file)
``fuse``           ``--calib-dir CAL``              reads ``CAL/STEM.json`` as that log's ``--calib``
``align fine``     ``--json-dir DIR``               ``DIR/STEM.json``
``align fine``     ``--plot``                       ``DIR/STEM.png``
both               ``--summary CSV``                the campaign table (default ``DIR/campaign.csv``)
=================  ===============================  =======================================

Each output equals the one a one-log run of the same command writes (same messages, same
payload bytes; ``align fine``'s JSON to the last digits, which BLAS's thread count moves: a
worker runs one): the configuration and alignment files are read once by the client, with the
paths as given, and sent to the workers. Each task stages its files as a one-log run does (in
place only when it succeeded). A log that fails (unreadable, no PHINS, nothing to fuse, a worker
lost) is reported with its reason; the others complete, and the command exits 1 at the end.
Ctrl-C: the client sets a Dask event that every fuse task reads at its next window (it then ends
there and removes its files; an align task not yet started does not start), writes the table
with the logs done as ``ok`` and the others as ``interrupted``, and exits 130; a second Ctrl-C
cancels at once. The embedded cluster's workers ignore SIGINT, which a terminal sends to the
whole process group: the client decides. The summary table (:data:`SUMMARY_COLUMNS`) has one
row per log, in the order given. Progress: one line per finished log; on a terminal also a line
with the overall fraction and each running log's fraction (the workers publish it as Dask
events, topic :data:`TOPIC`).
"""

from __future__ import annotations

import contextlib
import csv
import ctypes
import io
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from acq.atomic_file import discard, temps_of
from acq.errors import PolecalError
from polecal.commands.options import positive_int
from polecal.outputs import StagedOutputs, check_output, write_json

__all__ = ["SUMMARY_COLUMNS", "TOPIC", "CampaignProgress", "Outcome", "allocate_as_one_run", "core_to_spare",
           "extend_parser", "log_stem", "reads_and_writes_beside", "route", "run_align_campaign", "run_fuse_campaign",
           "usable_cpus", "write_summary"]

STOP_POLL_S = 0.2
"""Least time between two questions of a task to the scheduler whether the campaign was stopped, s."""
TOPIC = "polecal-campaign-progress"
"""Dask event topic of the per-log progress: messages ``{"index": i, "fraction": f}``."""
PROGRESS_INTERVAL_S = 0.5
"""Least time between two progress events of one task, s."""
SUMMARY_COLUMNS = (
    "log", "status", "reason", "output", "span_s", "samples", "adv_samples",
    "q_b_to_mu", "gyro_bias_radps", "time_offset_ms", "clock_skew_ppm", "alignment",
    "current_n_mps", "current_e_mps", "current_d_mps", "current_std_n_mps", "current_std_e_mps",
    "current_std_d_mps", "current_valid", "flags", "wall_s",
)
"""Columns of the campaign table. span_s: log time fused (fuse) or used (align); samples: GX3
samples fused / rate intervals used; q_b_to_mu … clock_skew_ppm: the alignment applied (fuse) or
found (align); alignment: where it came from (fuse) or the solver's message (align);
current_*: mean and standard deviation per NED axis over the ADV samples with a current (m/s),
current_valid their number; flags: fusion events and current quality flags by kind with their
counts (fuse), or notes (align); wall_s: the task's wall time on its worker."""


@dataclass(frozen=True)
class _Spec:
    """How a command takes part in campaigns: its one-log output option (dest), its output
    directory option, its per-log file options (a file name with one log, a flag in a campaign)."""

    out: str
    out_dir: str
    out_dir_help: str
    files: tuple[str, ...]
    calib_dir: bool = False


_SPECS = {
    "fuse": _Spec("out", "--out-dir", "fuse every LOG: DIR/STEM.mcap each (and its exports), DIR/campaign.csv",
                  ("csv", "current_csv", "netcdf"), calib_dir=True),
    "align fine": _Spec("json", "--json-dir", "align every LOG: DIR/STEM.json each, DIR/campaign.csv", ("plot",)),
}


def extend_parser(parser, command: str) -> None:
    """Let ``command``'s parser take several logs (module docstring): LOG becomes LOG [LOG …], the
    one-log output option is no longer required by argparse (:func:`route` checks it), the per-log
    file options may be given without a file name, and the campaign options are added."""
    spec = _SPECS[command]
    for action in parser._actions:  # the options as the command module defined them
        if action.dest == "log":
            action.nargs = "+"
            action.help = "polecal MCAP log(s); several (or --out-dir/--json-dir) run as a campaign on Dask"
        elif action.dest == spec.out:
            action.required = False
        elif action.dest in spec.files:
            action.nargs, action.const = "?", True
            action.help = f"{action.help} (in a campaign: no file name, one per log in the output directory)"
    group = parser.add_argument_group("campaign (several logs at once on Dask distributed)")
    group.add_argument(spec.out_dir, metavar="DIR", help=spec.out_dir_help)
    if spec.calib_dir:
        group.add_argument("--calib-dir", metavar="CAL",
                           help="per-log alignment: CAL/STEM.json (e.g. from polecal align fine --json-dir CAL)")
    group.add_argument("--summary", metavar="CSV", help="campaign table (default: DIR/campaign.csv)")
    group.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on this Dask scheduler (e.g. tcp://host:8786) instead of a local cluster")
    group.add_argument("--workers", type=positive_int, metavar="N",
                       help="local cluster: N processes of one thread (default: the CPUs, at most one per log)")


class UsageError(PolecalError):
    """Options that do not go together (exit status 2, as argparse's usage errors)."""


def route(args, command: str) -> int | None:
    """Run ``command`` as a campaign when asked (several logs, or the output directory given) and
    return its exit status; else check the one-log options, make ``args.log`` the one log and
    return None (the command's own path runs, unchanged)."""
    spec = _SPECS[command]
    dest = spec.out_dir.lstrip("-").replace("-", "_")
    try:
        if getattr(args, dest) is not None or len(args.log) > 1:
            return (run_fuse_campaign if command == "fuse" else run_align_campaign)(args)
        for option in ("summary", "scheduler", "workers") + (("calib_dir",) if spec.calib_dir else ()):
            if getattr(args, option) is not None:
                raise UsageError(f"--{option.replace('_', '-')} goes with {spec.out_dir} DIR (a campaign)")
        if getattr(args, spec.out) is None:
            raise UsageError(f"the following arguments are required: --{spec.out} (or {spec.out_dir} DIR)")
        for option in spec.files:
            if getattr(args, option) is True:
                raise UsageError(f"--{option.replace('_', '-')} needs a file name with one log and --{spec.out}")
    except UsageError as exc:
        print(f"polecal {command}: error: {exc}", file=sys.stderr)
        return 2
    args.log = args.log[0]
    return None


def log_stem(log: str) -> str:
    """The name outputs of ``log`` are named after: its file name without ``.mcap``."""
    name = Path(log).name
    return name[:-5] if name.lower().endswith(".mcap") and len(name) > 5 else name


@dataclass
class Outcome:
    """One log's row of the campaign table (:data:`SUMMARY_COLUMNS`)."""

    log: str
    status: str = "ok"
    reason: str = ""
    output: str = ""
    values: dict = field(default_factory=dict)
    wall_s: float = math.nan
    wrote: bool = False
    """Whether its files were put in place (an ``align fine`` that refused the log writes its JSON)."""
    beside: bool = False
    """Whether it was read and written in child processes beside its worker (:func:`reads_and_writes_beside`)."""

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def row(self) -> dict:
        row = {c: "" for c in SUMMARY_COLUMNS}
        row.update({k: _cell(v) for k, v in self.values.items()})
        row.update(log=self.log, status=self.status, reason=self.reason, output=self.output if self.wrote else "",
                   wall_s=_cell(self.wall_s))
        return row


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if not math.isfinite(value) else f"{value:.9g}"
    if isinstance(value, list | tuple | np.ndarray):
        return " ".join(f"{float(v):.9g}" for v in value)
    return str(value)


def write_summary(path: str | Path, outcomes: list[Outcome]) -> None:
    """The campaign table as CSV at ``path``."""
    try:
        with open(path, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=SUMMARY_COLUMNS)
            writer.writeheader()
            for outcome in outcomes:
                writer.writerow(outcome.row())
    except OSError as exc:
        raise PolecalError(f"cannot write the campaign table {path}: {exc.strerror or exc}") from None


# --- worker side ------------------------------------------------------------------------------

class _Reporter:
    """Progress callback of a task: a Dask event at most every :data:`PROGRESS_INTERVAL_S`."""

    def __init__(self, index: int):
        self.index = index
        self._last = -math.inf
        try:
            from distributed import get_worker

            self._worker = get_worker()
        except ValueError:  # not on a Dask worker (called directly)
            self._worker = None

    def __call__(self, fraction: float, _summary=None) -> None:
        now = time.monotonic()
        if self._worker is None or (now - self._last < PROGRESS_INTERVAL_S and fraction < 1.0):
            return
        self._last = now
        self._worker.log_event(TOPIC, {"index": self.index, "fraction": float(fraction)})


class _CampaignStop:
    """The campaign's Ctrl-C as seen by a task: :meth:`is_set` asks the Dask event ``name`` the
    client sets (:func:`_execute`), at once the first time, then at most every :data:`STOP_POLL_S`;
    never set outside a Dask worker."""

    def __init__(self, name: str | None):
        self.name, self._event, self._asked, self._set = name, None, -math.inf, False

    def is_set(self) -> bool:
        if self.name is None or self._set or time.monotonic() - self._asked < STOP_POLL_S:
            return self._set
        self._asked = time.monotonic()
        try:
            from distributed import Event

            self._event = self._event or Event(self.name)
            self._set = bool(self._event.is_set())
        except (ValueError, OSError, TimeoutError, RuntimeError):  # not on a worker, or the scheduler gone
            self._set = False
        return self._set


def _abort_name(stop_name: str | None) -> str | None:
    """The event of a second Ctrl-C: no task puts its files in place any more."""
    return None if stop_name is None else f"{stop_name}-abort"


def _aborted(plan: dict) -> bool:
    """Whether the campaign of ``plan`` was stopped by a second Ctrl-C (asked now)."""
    return _CampaignStop(_abort_name(plan.get("stop"))).is_set()


class _Stopped(Exception):
    """A task that ended its log early on the campaign's Ctrl-C: its staged files are removed."""


class _CurrentStatistics:
    """Stands in the place of fuse_log's current export: counts the current and its quality flags
    per batch (fusion.product.quality, as the export does), and passes each batch on to ``export``.
    ``samples`` and ``flagged`` count as :class:`fusion.offline.fused_log.CurrentExport`'s do."""

    def __init__(self, export):
        self.export = export
        self.n = 0
        self.sum = np.zeros(3)
        self.sum2 = np.zeros(3)
        self.flags: dict[str, int] = {}
        self.samples = self.flagged = 0

    def __call__(self, batch, events, utc_offset_s: float) -> None:
        from fusion.product.quality import AGAINST_THE_CURRENT, FLAG_MASKS, FLAG_MEANINGS, fill_missing, quality_flags

        if self.export is not None:
            self.export(batch, events, utc_offset_s)
        if batch.current is None:
            return
        current = fill_missing(batch.current, batch.adv.t_s)
        flags = quality_flags(current, batch.adv, batch.fusion, events=events)
        self.samples += len(current.t_s)
        self.flagged += int(np.count_nonzero(flags & AGAINST_THE_CURRENT))
        for mask, meaning in zip(FLAG_MASKS, FLAG_MEANINGS, strict=True):
            count = int(np.count_nonzero(flags & mask))
            if count:
                self.flags[meaning] = self.flags.get(meaning, 0) + count
        values = current.current_ned_mps[np.isfinite(current.current_ned_mps).all(axis=1)]
        self.n += len(values)
        self.sum += values.sum(axis=0)
        self.sum2 += (values**2).sum(axis=0)

    def close(self) -> None:
        if self.export is not None:
            self.export.close()

    def values(self) -> dict:
        if self.n == 0:
            return {"current_valid": 0}
        mean = self.sum / self.n
        std = np.sqrt(np.maximum(self.sum2 / self.n - mean**2, 0.0) * self.n / max(self.n - 1, 1))
        out = {f"current_{axis}_mps": float(m) for axis, m in zip("ned", mean, strict=True)}
        out.update({f"current_std_{axis}_mps": float(s) for axis, s in zip("ned", std, strict=True)})
        out["current_valid"] = self.n
        return out


def _alignment_values(alignment) -> dict:
    return {"q_b_to_mu": alignment.q_b_to_mu, "gyro_bias_radps": alignment.gyro_bias_radps,
            "time_offset_ms": alignment.time_offset_s * 1e3, "clock_skew_ppm": alignment.clock_skew_ppm,
            "alignment": alignment.source}


M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
"""glibc's ``mallopt`` parameters (malloc.h)."""
MMAP_THRESHOLD_MAX = 32 << 20 if ctypes.sizeof(ctypes.c_void_p) == 8 else 512 << 10
"""glibc's DEFAULT_MMAP_THRESHOLD_MAX, bytes (32 MiB on 64-bit systems, 512 kB on 32-bit ones): the
highest its dynamic mmap threshold goes; the dynamic trim threshold is twice the mmap threshold."""
_ALLOCATOR_VARIABLES = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TOP_PAD_", "MALLOC_MMAP_MAX_", "GLIBC_TUNABLES")
"""Environment variables of glibc's allocator besides the trim threshold: one set is the user's choice."""


def allocate_as_one_run() -> bool:
    """Give this worker process the allocator of a one-log run, if Dask's environment changed it;
    returns whether it did.

    A Dask nanny starts its workers with ``MALLOC_TRIM_THRESHOLD_=65536`` (the
    ``distributed.nanny.pre-spawn-environ`` default). Setting any such variable freezes glibc's
    mmap threshold at 128 kB, so every array of a window above that is mapped, faulted in page by
    page and unmapped again: a fuse task ran at half the speed of a one-log run (9.2 s against
    4.6 s for a 20-minute log). The embedded cluster leaves the variable out (:func:`_client`);
    on a cluster the user runs, this sets the thresholds where glibc's dynamic ones end
    (:data:`MMAP_THRESHOLD_MAX`, twice that for the trim), so memory is still given back above
    that. Only when the variable holds the value of Dask's configuration: a value of the user's
    own, another of :data:`_ALLOCATOR_VARIABLES` set, or a C library without ``mallopt`` (musl,
    macOS, Windows) leaves the allocator as it is."""
    trim = os.environ.get("MALLOC_TRIM_THRESHOLD_")
    if trim is None or any(name in os.environ for name in _ALLOCATOR_VARIABLES):
        return False
    import dask
    import distributed  # noqa: F401 - its configuration's defaults (a worker has it imported already)

    if trim != str(dask.config.get("distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_", None)):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError, TypeError):  # no such C library (TypeError: Windows has no CDLL(None))
        return False
    mapped = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX)
    return bool(mapped) and bool(mallopt(M_TRIM_THRESHOLD, 2 * MMAP_THRESHOLD_MAX))


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask, where the system has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def reads_and_writes_beside(tasks_per_host: dict[str, int]) -> bool:
    """Whether a fuse task on this worker reads and writes in two child processes, as a one-log run
    does (:func:`fusion.offline.fuse_log.fuse_log`'s ``background``): when the worker's process may
    start processes (it is not daemonic: ``distributed.worker.daemon``) and this machine has at least
    two CPUs (:func:`usable_cpus`) for each task that can run on it at once — ``tasks_per_host``, the
    cluster's threads per host when the campaign started (:func:`_tasks_per_host`); a host not in it
    counts as one task per CPU. The children then fuse on a core that would otherwise idle; on a
    machine whose cores the workers already fill, they would only compete with the other tasks."""
    import multiprocessing

    from distributed import get_worker
    from distributed.comm import get_address_host

    if multiprocessing.current_process().daemon:
        return False
    try:
        host = get_address_host(get_worker().address)
    except ValueError:  # not on a Dask worker (a task called in the client's process): no cluster to count
        host = None
    cpus = usable_cpus()
    return core_to_spare(cpus, tasks_per_host.get(host, cpus))


def core_to_spare(cpus: int, tasks: int) -> bool:
    """Whether ``cpus`` CPUs give each of ``tasks`` fuse tasks running at once a second core for its
    reader and writer (:func:`reads_and_writes_beside`)."""
    return cpus >= 2 * tasks


def _tasks_per_host(client) -> dict[str, int]:
    """The tasks the cluster of ``client`` can run at once on each of its hosts (its workers' threads)."""
    tasks: dict[str, int] = {}
    for worker in client.scheduler_info()["workers"].values():
        tasks[worker["host"]] = tasks.get(worker["host"], 0) + int(worker["nthreads"])
    return tasks


def fuse_task(index: int, plan: dict) -> Outcome:
    """One log of a fuse campaign, on a worker: what ``polecal fuse LOG --out …`` does, with the
    options of ``plan`` (:func:`run_fuse_campaign`), in the worker's process or with its reader and
    writer beside it (:func:`reads_and_writes_beside`)."""
    from fusion.offline.fuse_log import Alignment, fuse_log
    from fusion.offline.fused_log import CurrentExport

    allocate_as_one_run()
    started = time.perf_counter()
    outcome = Outcome(plan["log"], output=plan["shown"])
    outcome.beside = reads_and_writes_beside(plan.get("tasks_per_host", {}))
    stop = _CampaignStop(plan.get("stop"))
    try:
        if stop.is_set():
            raise _Stopped
        config, args = plan["config"], plan["args"]
        alignment = plan["alignment"]
        outputs = StagedOutputs(inputs=[plan["path"]])  # as a one-log run: in place only when it succeeded
        temp = {name: outputs.add(plan[name], "--out-dir") for name in ("out", "csv", "current_csv", "netcdf")}
        export = None
        if plan["current_csv"] or plan["netcdf"]:
            export = CurrentExport(temp["current_csv"], temp["netcdf"],
                                   attrs={"source": f"polecal fuse {plan['log']}", "fusion_model": args["model"]})
        stats = _CurrentStatistics(export)
        command = {"log": plan["log"], "calib": plan["calib"], "window": args["window"]}
        with contextlib.redirect_stderr(io.StringIO()), outputs:
            summary = fuse_log(plan["path"], temp["out"], config=config, alignment=alignment, model=args["model"],
                               smooth=not args["no_smooth"], span=args["window"], csv=temp["csv"], export=stats,
                               progress=_Reporter(index), run_config={"command": command}, background=outcome.beside,
                               stop=stop)
            if summary.interrupted or _aborted(plan):
                raise _Stopped  # a campaign keeps whole logs only: this one is fused again by a new run
        outcome.wrote = True
        used = alignment or Alignment.from_config(config)
        events = [f"{kind} {n}" for kind, n in sorted(summary.events.items())]
        flags = [f"{kind} {n}" for kind, n in sorted(stats.flags.items())]
        outcome.values = {"span_s": summary.log_span_s, "samples": summary.gx3_samples,
                          "adv_samples": summary.adv_samples, **_alignment_values(used), **stats.values(),
                          "flags": "; ".join(events + flags + [f"note: {n}" for n in summary.notes]
                                             + [f"WARNING: {w}" for w in summary.warnings])}
    except _Stopped:
        outcome.status, outcome.reason = "interrupted", INTERRUPTED
    except PolecalError as exc:
        outcome.status, outcome.reason = "failed", str(exc)
    except Exception as exc:  # noqa: BLE001 - a campaign reports any failure of one log and goes on
        outcome.status, outcome.reason = "failed", f"{type(exc).__name__}: {exc}"
    outcome.wall_s = time.perf_counter() - started
    return outcome


def align_task(index: int, plan: dict) -> Outcome:
    """One log of an align-fine campaign, on a worker: what ``polecal align fine LOG --json …`` does."""

    from acq.log.arrays import load_log_arrays
    from polecal.fine_run import solve_fine_arrays

    allocate_as_one_run()
    started = time.perf_counter()
    outcome = Outcome(plan["log"], output=plan["shown"])
    report = _Reporter(index)
    try:
        if _CampaignStop(plan.get("stop")).is_set():
            raise _Stopped
        args = plan["args"]
        report(0.0)
        arrays = load_log_arrays(plan["path"], adv=None, orientation=False)  # as polecal align fine reads it
        report(0.5)
        result = solve_fine_arrays(arrays, plan["config"], args["window"], estimate_time=not args["no_time"])
        doc = result.to_json_dict()
        outputs = StagedOutputs(inputs=[plan["path"]])  # as a one-log run: in place only when it succeeded
        json_path, plot_path = outputs.add(plan["out"], "--json-dir"), outputs.add(plan["plot"], "--plot", plot=True)
        with outputs:
            outputs.write(json_path, write_json, doc)  # as polecal align fine --json writes it
            if plot_path is not None:
                from calib import frames
                from calib.report_plots import plot_fine_align

                nav = arrays.phins
                q_b_to_w = frames.quat_from_rph(nav.roll_rad, nav.pitch_rad, nav.heading_rad)
                plot_fine_align(result, arrays.gx3.t_s, arrays.gx3.gyro_radps, nav.t_s, q_b_to_w, plot_path)
            if _aborted(plan):
                raise _Stopped
        outcome.wrote = True  # (a refused alignment writes its JSON too, as a one-log run does)
        outcome.values = {"span_s": float(doc["window_s"][1] - doc["window_s"][0]), "samples": doc["samples_used"],
                          "q_b_to_mu": doc["q_b_to_mu"], "gyro_bias_radps": doc["gyro_bias_radps"],
                          "time_offset_ms": doc["time_offset_s"] * 1e3, "clock_skew_ppm": doc["clock_skew_ppm"],
                          "alignment": doc["message"], "flags": "; ".join(doc["notes"])}
        if not doc["success"]:
            outcome.status, outcome.reason = "failed", doc["message"]
    except _Stopped:
        outcome.status, outcome.reason = "interrupted", INTERRUPTED
    except PolecalError as exc:
        outcome.status, outcome.reason = "failed", str(exc)
    except Exception as exc:  # noqa: BLE001 - a campaign reports any failure of one log and goes on
        outcome.status, outcome.reason = "failed", f"{type(exc).__name__}: {exc}"
    report(1.0)
    outcome.wall_s = time.perf_counter() - started
    return outcome


# --- client side ------------------------------------------------------------------------------

def _plans(args, out_dir_option: str, outputs: Callable[[str, Path], dict]) -> tuple[Path, list[dict], Path]:
    """Output directory, one plan per log (outputs named after it), summary path; refuses clashes."""
    out_dir = Path(getattr(args, out_dir_option.lstrip("-").replace("-", "_")))
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PolecalError(f"{out_dir_option} {out_dir}: cannot create it: {exc.strerror or exc}") from None
    summary = check_output(args.summary, "--summary") if args.summary else out_dir / "campaign.csv"
    seen: dict[Path, str] = {summary.resolve(): "the campaign table"}
    plans = []
    for log in args.log:
        stem = log_stem(log)
        plan = {"log": log, "path": str(Path(log).resolve()), "stem": stem}
        for name, path in outputs(stem, out_dir).items():
            if path is None:
                plan[name] = None
                continue
            key = Path(path).resolve()
            if key in seen:
                raise UsageError(f"{log}: its output {path} would overwrite that of {seen[key]}"
                                 " (two logs with the same file name, or a log named like the table)")
            if key == Path(plan["path"]):
                raise UsageError(f"{log}: its output {path} is the input log itself")
            seen[key] = log
            plan[name] = str(key)
            if name == "out":
                plan["shown"] = str(path)
        plans.append(plan)
    return out_dir, plans, summary


def _refuse_file_names(args, options: tuple[str, ...], out_dir_option: str) -> None:
    for option in options:
        value = getattr(args, option.lstrip("-").replace("-", "_"))
        if isinstance(value, str):
            raise UsageError(f"{option} takes no file name in a campaign (got {value!r}): each log's file is "
                             f"named after it in {out_dir_option} DIR")


def run_fuse_campaign(args) -> int:
    """``polecal fuse LOG … --out-dir DIR`` (module docstring)."""
    from calib.config import load_config
    from fusion.offline.fuse_log import load_alignment

    _refuse_file_names(args, ("--csv", "--current-csv", "--netcdf"), "--out-dir")
    if args.out is not None:
        raise UsageError("--out names one output: with several logs or --out-dir, leave it out")
    if args.out_dir is None:
        raise UsageError("several logs need --out-dir DIR (one fused log per input, named after it)")
    if args.calib and args.calib_dir:
        raise UsageError("--calib and --calib-dir: give one (the same alignment for every log, or one per log)")
    if args.calib_dir and not Path(args.calib_dir).is_dir():
        raise UsageError(f"--calib-dir {args.calib_dir}: no such folder (it holds STEM.json of each log, "
                         "from polecal align fine LOG … --json-dir)")
    config = load_config(args.config)
    common = load_alignment(args.calib) if args.calib else None

    def outputs(stem: str, out_dir: Path) -> dict:
        return {"out": out_dir / f"{stem}.mcap", "csv": out_dir / f"{stem}.csv" if args.csv else None,
                "current_csv": out_dir / f"{stem}.current.csv" if args.current_csv else None,
                "netcdf": out_dir / f"{stem}.nc" if args.netcdf else None}

    _, plans, summary = _plans(args, "--out-dir", outputs)
    options = {"model": args.model, "no_smooth": args.no_smooth, "window": args.window}
    early: dict[int, Outcome] = {}
    for i, plan in enumerate(plans):
        plan.update(config=config, args=options, alignment=common, calib=args.calib)
        if args.calib_dir:
            calib = str(Path(args.calib_dir) / f"{plan['stem']}.json")
            plan["calib"] = calib
            try:
                plan["alignment"] = load_alignment(calib)
            except PolecalError as exc:
                early[i] = Outcome(plan["log"], "failed", str(exc), plan["shown"])
    return _execute("fuse", fuse_task, plans, early, args, summary)


def run_align_campaign(args) -> int:
    """``polecal align fine LOG … --json-dir DIR`` (module docstring)."""
    from calib.config import load_config

    _refuse_file_names(args, ("--plot",), "--json-dir")
    if args.json is not None:
        raise UsageError("--json names one output: with several logs or --json-dir, leave it out")
    if args.json_dir is None:
        raise UsageError("several logs need --json-dir DIR (one alignment JSON per input, named after it)")
    if args.write_config:
        raise UsageError("--write-config takes one log's result: run it on that log alone")
    config = load_config(args.config)

    def outputs(stem: str, out_dir: Path) -> dict:
        return {"out": out_dir / f"{stem}.json", "plot": out_dir / f"{stem}.png" if args.plot else None}

    _, plans, summary = _plans(args, "--json-dir", outputs)
    options = {"window": args.window, "no_time": args.no_time}
    for plan in plans:
        plan.update(config=config, args=options)
    return _execute("align fine", align_task, plans, {}, args, summary)


LOCAL_CLUSTER_SETTINGS = {"distributed.worker.profile.enabled": False, "distributed.worker.daemon": False,
                          "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}
"""Dask configuration of the embedded cluster, held for its whole life (a nanny that restarts a lost
worker reads it again). No statistical profiler in the workers: the campaign has no dashboard to
show its profiles, and it samples every task's stack (the framers no longer mind the frames it
holds: tests/acq/test_framer_buffers.py). Workers that are not daemonic, so that a fuse task may
start its reader and writer (:func:`reads_and_writes_beside`); the nannies still stop them with the
cluster. No ``MALLOC_TRIM_THRESHOLD_`` in the workers' environment (Dask's default sets 65536;
:func:`allocate_as_one_run` says what it costs): glibc's own dynamic thresholds, as in a one-log
run; a streaming task's memory is bounded anyway."""


@contextlib.contextmanager
def _client(scheduler: str | None, workers: int):
    """A Dask client: of the cluster at ``scheduler`` (left running), or of a local cluster of
    ``workers`` single-threaded processes (closed at the end)."""
    import dask
    from distributed import Client

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise PolecalError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        with client:
            yield client
        return
    with dask.config.set(LOCAL_CLUSTER_SETTINGS):
        try:
            cluster, blocked = _start_local_cluster(workers)
        except (OSError, RuntimeError, TimeoutError) as exc:
            raise PolecalError(f"cannot start a local Dask cluster of {workers} workers: {exc}") from None
        with cluster, Client(cluster) as client:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)  # a Ctrl-C during the start is raised now
            yield client


def _start_local_cluster(workers: int):
    """A :class:`distributed.LocalCluster` of ``workers`` single-threaded processes, started with
    SIGINT blocked in this thread; returns it and the signal mask to restore once the client is up.

    Ctrl-C is the client's to handle (:func:`_execute`): the worker processes, which share the
    terminal's process group, start with SIGINT ignored and blocked (both inherited; Python keeps an
    ignored SIGINT ignored), as does the cluster's event-loop thread, which spawns them. Blocked here
    too, a Ctrl-C during the start stays pending (Linux discards no blocked signal) and comes once
    the mask is restored."""
    import logging

    from distributed import LocalCluster

    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    interrupt = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                            silence_logs=logging.ERROR), blocked
    except BaseException:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        raise
    finally:
        signal.signal(signal.SIGINT, interrupt)


def _execute(command: str, task, plans: list[dict], early: dict[int, Outcome], args, summary: Path) -> int:
    outcomes: dict[int, Outcome] = dict(early)
    todo = [i for i in range(len(plans)) if i not in early]
    workers = args.workers or max(1, min(usable_cpus(), len(todo)))
    progress = CampaignProgress(command, [p["log"] for p in plans])
    for i in early:
        progress.finished(i, outcomes[i])
    interrupted = False
    previous_term = signal.signal(signal.SIGTERM, _raise_interrupt)  # SIGTERM (timeout, systemd) as Ctrl-C
    try:
        if todo:
            interrupted = _run_tasks(args, workers, task, plans, todo, outcomes, progress)
    except KeyboardInterrupt:  # while the cluster started or closed
        interrupted = True
    finally:
        signal.signal(signal.SIGTERM, previous_term)
    ordered = [outcomes.get(i) or Outcome(plans[i]["log"], "interrupted", INTERRUPTED, plans[i]["shown"])
               for i in range(len(plans))]
    write_summary(summary, ordered)
    if args.scheduler is None:  # the local workers are stopped now: remove what a stopped or lost one left
        _discard_partial(plans)  # (a log fused again after its worker was lost: its first try's files too)
    if interrupted:
        return progress.interrupted(ordered, summary)
    return progress.done(ordered, summary)


def _raise_interrupt(_signum, _frame) -> None:
    raise KeyboardInterrupt


def _run_tasks(args, workers: int, task, plans: list[dict], todo: list[int], outcomes: dict[int, Outcome],
               progress) -> bool:
    """Run the ``todo`` plans as Dask tasks, filling ``outcomes``; whether a Ctrl-C stopped them."""
    from distributed import Event, as_completed

    interrupted = False
    with _client(args.scheduler, workers) as client:
        client.subscribe_topic(TOPIC, progress.event)
        stop_name = f"polecal-stop-{os.getpid()}-{time.time_ns()}"
        tasks_per_host = _tasks_per_host(client)
        for i in todo:
            plans[i].update(stop=stop_name, tasks_per_host=tasks_per_host)
        futures = {client.submit(task, i, plans[i], key=f"polecal-{task.__name__}-{i}-{os.getpid()}-"
                                 f"{time.time_ns()}", pure=False, retries=0): i for i in todo}

        def collect(pending) -> None:
            for future in as_completed(pending):
                i = futures[future]
                try:
                    outcome = future.result()
                except Exception as exc:  # noqa: BLE001 - a worker lost, a task not run
                    outcome = Outcome(plans[i]["log"], "failed", f"{type(exc).__name__}: {exc}", plans[i]["shown"])
                outcomes[i] = outcome
                progress.finished(i, outcome)

        events = [Event(name, client=client) for name in (stop_name, _abort_name(stop_name))]
        aborted = False
        try:
            collect(futures)
        except KeyboardInterrupt:  # each running log ends at its next window; the logs done are kept
            interrupted = True
            progress.stopping()
            try:
                events[0].set()
                collect([f for f, i in futures.items() if i not in outcomes])
            except KeyboardInterrupt:  # again: stop now, and no task puts its files in place any more
                aborted = True
                events[1].set()
                client.cancel(list(futures))
        finally:
            client.unsubscribe_topic(TOPIC)
            for event in events if not aborted else ():  # (aborted: tasks may still run, and read them)
                with contextlib.suppress(Exception):  # a scheduler gone: nothing to tidy then
                    event.clear()  # the scheduler keeps no trace of this campaign
    return interrupted


INTERRUPTED = "Ctrl-C before it finished: nothing written for it (a new campaign of it writes it whole)"
"""Reason of an unfinished log in the table of an interrupted campaign."""
OUTPUT_NAMES = ("out", "csv", "current_csv", "netcdf", "plot")
"""The plan entries that name a log's output files."""


def _discard_partial(plans: list[dict]) -> None:
    """Remove the temporary files (:func:`acq.atomic_file.temp_name`) that the stopped workers left
    beside the outputs of ``plans``; no output itself is touched."""
    for plan in plans:
        for name in OUTPUT_NAMES:
            if plan.get(name):
                for temp in temps_of(plan[name]):
                    discard(temp)


class CampaignProgress:
    """What a campaign prints on ``stream`` (default stderr): a line per finished log, and on a
    terminal a line with the overall fraction and each running log's fraction."""

    def __init__(self, command: str, logs: list[str], stream=None):
        self.command, self.logs = command, logs
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.fraction: dict[int, float] = {}
        self.finished_logs: set[int] = set()
        self.started = time.perf_counter()
        self._lock = threading.Lock()  # events arrive on the Dask client's thread

    def event(self, event) -> None:
        """A Dask event ``(timestamp, {"index", "fraction"})`` of :data:`TOPIC`."""
        _, msg = event
        i = int(msg["index"])
        with self._lock:
            if i not in self.finished_logs:
                self.fraction[i] = float(msg["fraction"])
                self._status()

    def finished(self, index: int, outcome: Outcome) -> None:
        with self._lock:
            self._finished(index, outcome)

    def _finished(self, index: int, outcome: Outcome) -> None:
        self.finished_logs.add(index)
        self.fraction[index] = 1.0
        if outcome.ok:
            beside = ", read and written in child processes" if outcome.beside else ""
            line = f"ok      {outcome.log} -> {outcome.output} ({outcome.wall_s:.1f} s{beside})"
        elif outcome.status == "interrupted":
            line = f"stopped {outcome.log}: {outcome.reason}"
        else:
            line = f"FAILED  {outcome.log}: {outcome.reason}"
        self._say(line)
        self._status()

    def _say(self, line: str) -> None:
        """``line`` on a line of its own (on a terminal, in the place of the status line)."""
        if self.tty:
            self.stream.write("\r\x1b[2K")
        self.stream.write(line + "\n")

    def _status(self) -> None:
        if not self.tty:
            return
        overall = sum(self.fraction.values()) / max(len(self.logs), 1)
        running = [f"{log_stem(self.logs[i])} {100 * f:.0f} %" for i, f in sorted(self.fraction.items())
                   if i not in self.finished_logs]
        bar = "#" * int(20 * overall)
        line = (f"{self.command} [{bar:<20}] {100 * overall:5.1f} %  {len(self.finished_logs)}/{len(self.logs)} logs"
                + (f"; running: {', '.join(running)}" if running else ""))
        self.stream.write("\r\x1b[2K" + line[:200])
        self.stream.flush()

    def stopping(self) -> None:
        """The first Ctrl-C: say what happens next."""
        with self._lock:
            what = "stop at their next window" if self.command == "fuse" else "finish, and no other starts"
            self._say(f"{self.command}: Ctrl-C: the running logs {what} (Ctrl-C again: at once)")
            self.stream.flush()

    def interrupted(self, outcomes: list[Outcome], summary: Path) -> int:
        """The end of a campaign stopped by Ctrl-C: the logs finished are kept; exit status 130."""
        done = [o for o in outcomes if o.ok]
        left = [o for o in outcomes if o.status == "interrupted"]
        self._say(f"{self.command}: interrupted; {len(done)} of {len(outcomes)} logs done and kept, "
                  f"{len(left)} not finished, nothing written for them; table: {summary}")
        self.stream.flush()
        return 130

    def done(self, outcomes: list[Outcome], summary: Path) -> int:
        failed = [o for o in outcomes if not o.ok]
        wall = time.perf_counter() - self.started
        self._say(f"{self.command}: {len(outcomes) - len(failed)} of {len(outcomes)} logs done, "
                  f"{len(failed)} failed, in {wall:.1f} s; table: {summary}")
        for outcome in failed:
            self.stream.write(f"failed: {outcome.log}: {outcome.reason}\n")
        self.stream.flush()
        return 1 if failed else 0
