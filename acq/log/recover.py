"""Rewrite a cut or damaged MCAP log into a valid one (``polecal recover``, DESIGN.md §7).

A writer killed mid-log (SIGKILL, power loss, full disk) leaves a file whose last chunk is
cut and which has no summary or footer, so indexed readers refuse it. :func:`recover`
walks its records in order (:class:`acq.log.reader.McapScanner`), re-emits every schema,
channel, message (same log time, publish time, sequence and bytes), metadata and attachment
of each complete record into a new file written with polecal's options, and stops cleanly at
the first record it cannot decode. With :class:`acq.log.writer.LogWriter` flushing whole
chunks, that keeps everything up to the last flush. A file that was complete is copied the
same way (with a fresh summary) and reported as complete.
"""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Attachment

from acq.errors import LogFileError
from acq.log.reader import McapScanner, ScannedMessage, open_log
from acq.log.writer import MAGIC, new_mcap_writer

__all__ = ["RecoverReport", "default_output", "recover"]


@dataclass
class RecoverReport:
    """What :func:`recover` kept: messages per topic, bytes of the source kept and dropped."""

    source: Path
    output: Path
    complete: bool  # the source was a valid, finished MCAP file
    messages: Counter = field(default_factory=Counter)
    source_bytes: int = 0
    kept_bytes: int = 0  # of the source's data section, up to the end of the last good record
    stop_reason: str | None = None  # why the walk stopped before the end, if it did
    first_log_time_ns: int | None = None
    last_log_time_ns: int | None = None

    @property
    def dropped_bytes(self) -> int:
        """Bytes of the source after the last good record (0 for a complete file)."""
        return 0 if self.complete else self.source_bytes - self.kept_bytes

    @property
    def message_count(self) -> int:
        return sum(self.messages.values())

    def lines(self) -> list[str]:
        """The report as text lines, for the command line."""
        if self.complete:
            head = f"{self.source} is a complete, valid MCAP file; copied to {self.output}"
        else:
            head = (f"{self.source} was cut or damaged: {self.stop_reason}; recovered into {self.output}, "
                    f"dropping the last {self.dropped_bytes} of {self.source_bytes} bytes")
        out = [head, f"{self.message_count} messages on {len(self.messages)} topics"]
        width = max((len(t) for t in self.messages), default=0)
        out += [f"  {topic:<{width}}  {count}" for topic, count in sorted(self.messages.items())]
        if self.first_log_time_ns is not None:
            span = (self.last_log_time_ns - self.first_log_time_ns) / 1e9
            out.append(f"log time {self.first_log_time_ns} … {self.last_log_time_ns} ns ({span:.3f} s)")
        return out


def default_output(source: str | os.PathLike) -> Path:
    """``dive.mcap`` → ``dive.recovered.mcap``."""
    source = Path(source)
    return source.with_name(f"{source.stem}.recovered{source.suffix or '.mcap'}")


def recover(source: str | os.PathLike, output: str | os.PathLike, *,
            overwrite: bool = False) -> RecoverReport:
    """Rewrite ``source`` into a valid MCAP ``output`` holding every complete record; report it.

    The output is written beside itself as ``<output>.part`` and renamed when complete, then
    checked with :func:`acq.log.reader.open_log`.
    """
    source, output = Path(source), Path(output)
    if source.resolve() == output.resolve():
        raise LogFileError(f"recover would overwrite its source {source}: choose another output")
    if output.exists() and not overwrite:
        raise LogFileError(f"output {output} already exists (not overwriting it)")
    try:
        src = open(source, "rb")
    except FileNotFoundError:
        raise LogFileError(f"log file {source} does not exist") from None
    except OSError as exc:
        raise LogFileError(f"cannot read log file {source}: {exc.strerror or exc}") from None
    with src:
        size = os.fstat(src.fileno()).st_size
        if src.read(len(MAGIC)) != MAGIC:
            raise LogFileError(f"{source} is not an MCAP file (it does not start with the MCAP magic): "
                               "nothing to recover")
        src.seek(size - len(MAGIC))
        ends_with_magic = size >= 2 * len(MAGIC) and src.read(len(MAGIC)) == MAGIC
        report = RecoverReport(source, output, complete=False, source_bytes=size)
        partial = output.with_name(output.name + ".part")
        try:
            with open(partial, "wb") as dst:
                _copy(McapScanner(src), dst, report)
        except OSError as exc:
            partial.unlink(missing_ok=True)
            raise LogFileError(f"cannot write {partial}: {exc.strerror or exc}") from None
    if report.stop_reason is None:
        report.complete, report.stop_reason = _finished(source, ends_with_magic)
    os.replace(partial, output)
    written = open_log(output)
    if written.message_count != report.message_count:  # pragma: no cover - a bug, not bad input
        raise AssertionError(f"{output} holds {written.message_count} messages, "
                             f"expected {report.message_count}")
    return report


def _finished(source: Path, ends_with_magic: bool) -> tuple[bool, str | None]:
    """Whether a source whose data section is whole also has a readable summary and footer."""
    if not ends_with_magic:
        return False, "it has no footer after its DataEnd record"
    try:
        open_log(source)
    except LogFileError as exc:
        return False, f"its summary or footer is damaged ({exc})"
    return True, None


def _copy(scanner: McapScanner, dst, report: RecoverReport) -> None:
    """Re-emit what ``scanner`` yields into a new MCAP writer over ``dst``; fill ``report``."""
    writer = None
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    for item in scanner.items():
        if writer is None:
            writer = _start(dst, scanner)
        if isinstance(item, ScannedMessage):
            channel = item.channel
            new_id = channel_ids.get(channel.id)
            if new_id is None:
                schema_id = 0
                if channel.schema_id:
                    schema_id = schema_ids.get(channel.schema_id, 0)
                    if not schema_id:
                        schema = scanner.schemas[channel.schema_id]
                        schema_id = schema_ids[channel.schema_id] = writer.register_schema(
                            schema.name, schema.encoding, schema.data)
                new_id = channel_ids[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schema_id, dict(channel.metadata))
            writer.add_message(new_id, item.log_time, item.data, item.publish_time, item.sequence)
            report.messages[channel.topic] += 1
            t = item.log_time
            first, last = report.first_log_time_ns, report.last_log_time_ns
            report.first_log_time_ns = t if first is None else min(first, t)
            report.last_log_time_ns = t if last is None else max(last, t)
        elif isinstance(item, Attachment):
            writer.add_attachment(item.create_time, item.log_time, item.name, item.media_type, item.data)
        else:
            writer.add_metadata(item.name, dict(item.metadata))
    if writer is None:
        writer = _start(dst, scanner)
    writer.finish()
    report.kept_bytes = scanner.good_offset
    if not scanner.data_end:
        report.stop_reason = scanner.problem
    elif scanner.problem:  # pragma: no cover - the scanner stops at DataEnd
        report.stop_reason = scanner.problem


def _start(dst, scanner: McapScanner):
    writer = new_mcap_writer(dst)
    header = scanner.header
    if header is None:
        writer.start()
    else:
        writer.start(profile=header.profile, library=header.library)
    return writer
