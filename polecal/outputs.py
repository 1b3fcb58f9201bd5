"""The output files of a command: checked before the work starts, written under temporary names
beside their targets, and renamed into place together only when the command has succeeded.

    outputs = StagedOutputs(inputs=[args.log])
    json_path = outputs.add(args.json, "--json")              # checked now; a temporary path
    plot_path = outputs.add(args.plot, "--plot", plot=True)
    ...                                                       # the long work
    with outputs:                                             # writing to the temporary paths
        outputs.write(json_path, write_json, result)
        outputs.write(plot_path, plot, figure)
    # success: every file renamed into place (acq.atomic_file.publish); failure: none written

A check names the option, the path and the problem: a folder given for a file, a missing folder,
a folder that cannot be written (tried by creating a file in it, since permission bits say
nothing for root or on a read-only mount), the same file for two options, an input given as an
output.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from acq.atomic_file import OutputError, discard, publish, temp_name
from acq.errors import PolecalError

__all__ = ["PLOT_FORMATS", "OutputError", "StagedOutputs", "check_folder", "check_output", "write_json"]


PLOT_FORMATS = (".png", ".pdf", ".svg", ".svgz", ".eps", ".ps", ".jpg", ".jpeg", ".tif", ".tiff", ".webp")
"""File name endings of the figures matplotlib's Agg, PDF, SVG and PS backends write (the format
follows the name)."""


def check_output(path: str | os.PathLike, option: str, *, plot: bool = False) -> Path:
    """``path`` as a file a command may create or replace; :class:`OutputError` naming ``option``
    and the problem otherwise. ``plot``: the name must end in an image format matplotlib writes."""
    target = Path(path)
    if str(path) == "" or target.is_dir():
        raise OutputError(f"{option} {path}: is a folder; give a file name (e.g. {target / 'out'}"
                          f"{'.png' if plot else ''})")
    if plot and target.suffix.lower() not in PLOT_FORMATS:
        raise OutputError(f"{option} {path}: the file name must end in an image format (.png, .pdf, .svg, …)")
    folder = target.parent
    if not folder.exists():
        raise OutputError(f"{option} {path}: folder {folder} does not exist")
    if not folder.is_dir():
        raise OutputError(f"{option} {path}: {folder} is not a folder")
    problem = _write_problem(folder)
    if problem:
        raise OutputError(f"{option} {path}: cannot write in folder {folder} ({problem})")
    return target


def check_folder(path: str | os.PathLike, option: str) -> Path:
    """``path`` as a folder a command may create files in (it is created if missing, with its
    parents); :class:`OutputError` naming ``option`` and the problem otherwise."""
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{option} {path}: is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{option} {path}: cannot create the folder ({exc.strerror or exc})") from None
    problem = _write_problem(folder)
    if problem:
        raise OutputError(f"{option} {path}: cannot write in this folder ({problem})")
    return folder


def _write_problem(folder: Path) -> str | None:
    """Why a new file cannot be created in ``folder``, found by creating (and removing) one; None if it can."""
    try:
        fd, name = tempfile.mkstemp(dir=folder, prefix=".polecal-probe.")
    except OSError as exc:
        return exc.strerror or str(exc)
    os.close(fd)
    os.unlink(name)
    return None


def write_json(path: str | os.PathLike, obj) -> None:
    """``obj`` as indented JSON at ``path``."""
    import json

    with open(path, "w", encoding="utf-8") as fh:
        json.dump(obj, fh, indent=2)
        fh.write("\n")


class StagedOutputs:
    """A command's output files (module docstring). A context manager: on a normal exit every
    staged file is renamed into place and :attr:`written` names them; on an exception (Ctrl-C
    included) every temporary file is removed. A command that stops cleanly on Ctrl-C
    (:mod:`polecal.stop`) ends normally with valid files, which are then put in place."""

    def __init__(self, inputs=()):
        self._inputs = {Path(p).resolve(): str(p) for p in inputs if p is not None}
        self._staged: list[tuple[Path, Path, str]] = []  # (temporary, target, option)
        self.written: list[Path] = []
        self.unwritten: list[tuple[str, Path]] = []  # (option, target) of the outputs the command had nothing for

    def add(self, path: str | os.PathLike | None, option: str, *, plot: bool = False) -> Path | None:
        """Check ``path`` (None: no such output) and return the temporary path to write it to (not
        yet created: an output the command does not write is left as it was)."""
        if path is None:
            return None
        target = check_output(path, option, plot=plot)
        resolved = target.resolve()
        if resolved in self._inputs:
            raise OutputError(f"{option} {path} is the input {self._inputs[resolved]} itself; choose another file")
        for _, other, other_option in self._staged:
            if other.resolve() == resolved:
                raise OutputError(f"{option} {path}: the same file as {other_option}; give each output its own file")
        temp = temp_name(target)
        self._staged.append((temp, target, option))
        return temp

    def write(self, temp: Path, writer, *args, **kwargs):
        """``writer(temp, *args, **kwargs)``, with an operating-system error that names no file (a
        full disk under a library's write) turned into an :class:`OutputError` naming the output."""
        try:
            return writer(temp, *args, **kwargs)
        except OSError as exc:
            if exc.filename is not None:
                raise
            target, option = next((t, o) for p, t, o in self._staged if p == temp)
            raise OutputError(f"{option} {target}: cannot write it ({exc.strerror or exc})") from exc

    def commit(self) -> list[Path]:
        """Rename every staged file that was written into place; returns their targets."""
        done = []
        try:
            for temp, target, option in self._staged:
                if not temp.exists():
                    self.unwritten.append((option, target))
                    continue
                publish(temp, target)
                done.append(target)
        except OutputError as exc:
            self.discard()
            kept = f" ({', '.join(map(str, done))} already written)" if done else ""
            raise OutputError(f"{exc}{kept}") from None
        self._staged = []
        return done

    def discard(self) -> None:
        """Remove every temporary file; no target is touched."""
        for temp, _, _ in self._staged:
            discard(temp)
        self._staged = []

    def __enter__(self) -> StagedOutputs:
        return self

    def __exit__(self, kind, exc, tb) -> None:
        if kind is None:
            self.written = self.commit()
        else:
            written = [str(target) for temp, target, _ in self._staged if temp.exists()]
            removed = f" [partial {', '.join(written)} removed: a failed run writes nothing]" if written else ""
            self._name_targets(exc)
            self.discard()
            if removed and isinstance(exc, PolecalError) and exc.args and isinstance(exc.args[0], str):
                exc.args = (exc.args[0] + removed, *exc.args[1:])

    def _name_targets(self, exc: BaseException | None) -> None:
        """Put the targets' names in place of the temporary ones in an error's message and file names
        (a writer names the file it was given)."""
        def named(text):
            if not isinstance(text, str):
                return text
            for temp, target, _ in self._staged:
                text = text.replace(str(temp.resolve()), str(target.resolve())).replace(str(temp), str(target))
            return text

        if exc is None:
            return
        exc.args = tuple(named(a) for a in exc.args)
        if isinstance(exc, OSError):
            exc.filename, exc.filename2 = named(exc.filename), named(exc.filename2)
