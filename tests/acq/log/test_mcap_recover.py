"""``polecal recover``: cut, killed and damaged logs become valid files holding every flushed message.

Expected contents come from the mcap library (its summary's chunk index and its own chunk
decoder), and recovered files must pass the mcap library's SeekingReader with CRC checks.
"""

from __future__ import annotations

import io
import json
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, IndexType, Writer

import polecal.cli
from acq.errors import LogFileError
from acq.log.reader import iter_raw, open_log
from acq.log.recover import default_output, recover
from acq.log.writer import LogWriter
from tests.paths import REPO_ROOT

T0 = 1_760_000_000_000_000_000


def main(argv):
    """``polecal.cli.main`` with the commands of this module registered (until cli.py lists them)."""
    commands = {"recover": "polecal.commands.recover", "udev": "polecal.commands.udev"}
    saved = polecal.cli.COMMANDS
    polecal.cli.COMMANDS = commands
    try:
        return polecal.cli.main(argv)
    finally:
        polecal.cli.COMMANDS = saved


def payload(i: int) -> bytes:
    """Deterministic read number i, 4 to 83 bytes (shared with the child process below)."""
    return i.to_bytes(4, "little") + bytes((i * 7 + k) & 0xFF for k in range(i % 80))


def read_valid(path):
    """Messages of a file that the mcap library's indexed reader accepts, with CRCs checked."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        messages = [(c.topic, m.log_time, m.data, m.sequence)
                    for _, c, m in reader.iter_messages(log_time_order=False)]
    assert summary.statistics.message_count == len(messages)
    return messages


def write_log(path, n=2000, flush_every=50):
    clock = [0.0]
    with LogWriter(path, clock=lambda: clock[0], flush_interval_s=1.0) as log:
        log.write_config({"site": {"latitude_deg": 47.9}}, T0)
        for i in range(n):
            clock[0] = i / flush_every
            log.write_raw("gx3", payload(i), T0 + i * 1_000_000)
            if i % 10 == 0:
                log.write_json("/gx3/imu", {"ticks": i}, T0 + i * 1_000_000)
    return [payload(i) for i in range(n)]


def record_ends(data: bytes) -> list[int]:
    """End offset of every record of the data section, DataEnd included (spec: opcode u8, length u64)."""
    ends, offset = [], 8
    while offset + 9 <= len(data):
        opcode, length = data[offset], int.from_bytes(data[offset + 1:offset + 9], "little")
        offset += 9 + length
        ends.append(offset)
        if opcode == 0x0F:  # DataEnd
            break
    return ends


def chunk_starts(path) -> list[int]:
    with open(path, "rb") as f:
        return [index.chunk_start_offset for index in make_reader(f).get_summary().chunk_indexes]


def chunk_table(path):
    """(end offset, messages per topic) of each chunk, from the mcap library's summary and decoder."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        table = []
        for index in summary.chunk_indexes:
            f.seek(index.chunk_start_offset + 9)
            records = breakup_chunk(Chunk.read(ReadDataStream(f)))
            counts = {}
            for record in records:
                if hasattr(record, "channel_id"):
                    topic = summary.channels[record.channel_id].topic
                    counts[topic] = counts.get(topic, 0) + 1
            table.append((index.chunk_start_offset + index.chunk_length, counts))
    return table


def test_recover_keeps_every_complete_chunk_for_any_cut(tmp_path):
    path = tmp_path / "dive.mcap"
    reads = write_log(path)
    data = path.read_bytes()
    table = chunk_table(path)
    assert len(table) > 30
    rng = random.Random(5)
    ends = [end for end, _ in table]
    cuts = sorted(set(ends[::7] + [e + d for e in ends[::11] for d in (-1, 1, 9, 10)]
                      + [rng.randrange(8, len(data)) for _ in range(15)]))
    for cut in cuts:
        src = tmp_path / "cut.mcap"
        src.write_bytes(data[:cut])
        out = tmp_path / "out.mcap"
        report = recover(src, out, overwrite=True)
        kept = [counts for end, counts in table if end <= cut]
        expected = {}
        for counts in kept:
            for topic, count in counts.items():
                expected[topic] = expected.get(topic, 0) + count
        assert dict(report.messages) == expected, cut
        assert not report.complete and report.stop_reason
        # chunks, their message indexes, then the DataEnd record
        assert report.kept_bytes == max([e for e in record_ends(data) if e <= cut], default=report.kept_bytes)
        assert report.dropped_bytes == cut - report.kept_bytes
        messages = read_valid(out)
        raw = [d for topic, _, d, _ in messages if topic == "/gx3/raw"]
        assert raw == reads[:len(raw)]
        assert [s for topic, *_, s in messages if topic == "/gx3/raw"] == list(range(len(raw)))


def test_recover_of_a_complete_log_copies_it(tmp_path, capsys):
    path = tmp_path / "dive.mcap"
    reads = write_log(path, n=500)
    report = recover(path, tmp_path / "copy.mcap")
    assert report.complete and report.dropped_bytes == 0 and report.stop_reason is None
    assert report.messages == {"/gx3/raw": 500, "/gx3/imu": 50, "/polecal/config": 1}
    assert read_valid(tmp_path / "copy.mcap") == read_valid(path)
    assert [d for _, d in iter_raw(tmp_path / "copy.mcap", "gx3")] == reads
    assert open_log(tmp_path / "copy.mcap").profile == "polecal"
    assert "complete, valid" in report.lines()[0]


def test_recover_cut_inside_the_header_gives_an_empty_valid_log(tmp_path):
    path = tmp_path / "dive.mcap"
    write_log(path, n=10)
    (tmp_path / "cut.mcap").write_bytes(path.read_bytes()[:20])
    report = recover(tmp_path / "cut.mcap", tmp_path / "out.mcap")
    assert report.message_count == 0 and read_valid(tmp_path / "out.mcap") == []


def test_recover_stops_at_a_damaged_chunk(tmp_path):
    path = tmp_path / "dive.mcap"
    reads = write_log(path)
    table, starts = chunk_table(path), chunk_starts(path)
    data = bytearray(path.read_bytes())
    k = 10
    data[(starts[k] + table[k][0]) // 2] ^= 0x40  # one bit in the middle of chunk k
    (tmp_path / "bad.mcap").write_bytes(bytes(data))
    with pytest.raises(LogFileError, match="damaged.*polecal recover"):
        list(iter_raw(tmp_path / "bad.mcap", "gx3"))
    report = recover(tmp_path / "bad.mcap", tmp_path / "out.mcap")
    assert f"CHUNK record at byte {starts[k]}" in report.stop_reason
    raw = [d for topic, _, d, _ in read_valid(tmp_path / "out.mcap") if topic == "/gx3/raw"]
    assert raw == reads[:sum(c.get("/gx3/raw", 0) for _, c in table[:k])]


def test_recover_keeps_metadata_attachments_and_foreign_options(tmp_path):
    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.LZ4, index_types=IndexType.ALL, chunk_size=500)
        writer.start(profile="ros2", library="someone else")
        writer.add_metadata("dive", {"vehicle": "sentry", "dive": "275"})
        schema = writer.register_schema("s", "jsonschema", b'{"type":"object"}')
        channel = writer.register_channel("/gx3/imu", "json", schema, {"k": "v"})
        for i in range(200):
            writer.add_message(channel, T0 + i, b'{"i":%d}' % i, T0 + i + 1, i)
        writer.add_attachment(T0, T0, "notes.txt", "text/plain", b"deck notes")
        writer.flush()
        cut = f.tell()
        writer.finish()
    (tmp_path / "cut.mcap").write_bytes(path.read_bytes()[:cut + 3])
    report = recover(tmp_path / "cut.mcap", tmp_path / "out.mcap")
    assert report.messages == {"/gx3/imu": 200} and not report.complete
    with open(tmp_path / "out.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_header().profile == "ros2"
        assert [(m.name, m.metadata) for m in reader.iter_metadata()] == [("dive", {"vehicle": "sentry",
                                                                                    "dive": "275"})]
        assert [(a.name, a.media_type, a.data) for a in reader.iter_attachments()] == [
            ("notes.txt", "text/plain", b"deck notes")]
        got = [(c.topic, c.metadata, s.name, m.log_time, m.publish_time, m.sequence, m.data)
               for s, c, m in reader.iter_messages(log_time_order=False)]
    assert got == [("/gx3/imu", {"k": "v"}, "s", T0 + i, T0 + i + 1, i, b'{"i":%d}' % i) for i in range(200)]


def test_recover_refuses_bad_input(tmp_path):
    with pytest.raises(LogFileError, match="does not exist"):
        recover(tmp_path / "none.mcap", tmp_path / "out.mcap")
    (tmp_path / "text.mcap").write_text("hello\n")
    with pytest.raises(LogFileError, match="not an MCAP file"):
        recover(tmp_path / "text.mcap", tmp_path / "out.mcap")
    path = tmp_path / "dive.mcap"
    write_log(path, n=5)
    with pytest.raises(LogFileError, match="overwrite its source"):
        recover(path, path)
    (tmp_path / "out.mcap").write_bytes(b"keep me")
    with pytest.raises(LogFileError, match="already exists"):
        recover(path, tmp_path / "out.mcap")
    assert (tmp_path / "out.mcap").read_bytes() == b"keep me"


def test_default_output_name():
    assert default_output("logs/dive.mcap").as_posix() == "logs/dive.recovered.mcap"


def test_command_line(tmp_path, capsys):
    path = tmp_path / "dive.mcap"
    write_log(path, n=300)
    (tmp_path / "cut.mcap").write_bytes(path.read_bytes()[:-500])
    assert main(["recover", str(tmp_path / "cut.mcap")]) == 0
    out = capsys.readouterr().out
    assert "was cut or damaged" in out and "/gx3/raw" in out
    assert read_valid(tmp_path / "cut.recovered.mcap")
    assert main(["recover", str(tmp_path / "cut.mcap")]) == 1  # exists
    assert "already exists" in capsys.readouterr().err
    assert main(["recover", str(tmp_path / "cut.mcap"), "--force", "-o", str(tmp_path / "x.mcap")]) == 0
    assert main(["recover", str(path), "-o", str(tmp_path / "y.mcap")]) == 0
    assert "complete, valid" in capsys.readouterr().out
    assert main(["recover", str(tmp_path / "missing.mcap")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("polecal recover: error:") and "does not exist" in err
    assert len(err.splitlines()) == 1
    assert main(["recover", "--help"]) == 0


CHILD = textwrap.dedent("""
    import sys, time
    sys.path.append({root!r})  # tests from the checkout; the packages as installed
    from tests.acq.log.test_mcap_recover import payload
    from acq.log.writer import LogWriter
    log = LogWriter(sys.argv[1], flush_interval_s=0.2)
    i, last = 0, -1
    while True:
        log.write_raw("gx3", payload(i), {t0} + i * 1_000_000)
        i += 1
        flushed = log.stats.messages_flushed
        if flushed != last:
            print(flushed, flush=True)
            last = flushed
        time.sleep(0.0002)
""")


def test_sigkill_mid_log_then_recover(tmp_path):
    root = str(REPO_ROOT)
    script = tmp_path / "child.py"
    script.write_text(CHILD.format(root=root, t0=T0))
    path = tmp_path / "dive.mcap"
    child = subprocess.Popen([sys.executable, str(script), str(path)], stdout=subprocess.PIPE, text=True)
    try:
        reports, deadline = [], time.monotonic() + 20
        while len(reports) < 6 and time.monotonic() < deadline:
            line = child.stdout.readline()
            if not line:
                break
            reports.append(int(line))
        time.sleep(0.1)  # let it write on past the last report, into the next chunk
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    assert child.returncode == -signal.SIGKILL
    assert len(reports) == 6, "child did not report its flushes"
    flushed = reports[-1]
    assert flushed > 0
    with pytest.raises(LogFileError, match="truncated.*polecal recover"):
        open_log(path)
    with open(path, "rb") as f, pytest.raises(Exception):  # noqa: B017 - the mcap library refuses it too
        make_reader(f).get_summary()
    assert main(["recover", str(path)]) == 0
    messages = read_valid(tmp_path / "dive.recovered.mcap")
    assert len(messages) >= flushed
    assert messages == [("/gx3/raw", T0 + i * 1_000_000, payload(i), i) for i in range(len(messages))]


REAL_DISK = textwrap.dedent("""
    import json, os, shutil, sys
    sys.path.append({root!r})  # tests from the checkout; the packages as installed
    from acq.errors import LogFileError
    from acq.log.writer import LogWriter
    small, out = sys.argv[1], sys.argv[2]
    clock = [0.0]
    log = LogWriter(os.path.join(small, "dive.mcap"), clock=lambda: clock[0], flush_interval_s=1.0)
    flushed, error = 0, None
    try:
        for i in range(100000):
            clock[0] = i / 20
            flushed = log.stats.messages_flushed
            log.write_raw("gx3", i.to_bytes(4, "little") + os.urandom(60), {t0} + i)
    except LogFileError as exc:
        error = str(exc)
    log.close()
    shutil.copy(os.path.join(small, "dive.mcap"), out)
    print(json.dumps({{"flushed": flushed, "error": error}}))
""")


@pytest.mark.skipif(shutil.which("unshare") is None, reason="needs unshare(1) to mount a small tmpfs")
def test_real_disk_full_on_a_small_tmpfs(tmp_path):
    root = str(REPO_ROOT)
    script = tmp_path / "child.py"
    script.write_text(REAL_DISK.format(root=root, t0=T0))
    small = tmp_path / "small"
    small.mkdir()
    out = tmp_path / "copied.mcap"
    shell = f"mount -t tmpfs -o size=96k polecal-test {small} && exec {sys.executable} {script} {small} {out}"
    result = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c", shell],
                            capture_output=True, text=True, timeout=60)
    if result.returncode != 0 and not result.stdout:
        pytest.skip(f"cannot mount a tmpfs in a user namespace here: {result.stderr.strip()}")
    assert result.returncode == 0, result.stderr
    outcome = json.loads(result.stdout)
    assert outcome["error"] and "No space left on device" in outcome["error"]
    assert "dive.mcap" in outcome["error"]
    messages = [d for _, d in iter_raw(out, "gx3")]
    assert len(messages) == outcome["flushed"] > 100
    assert [int.from_bytes(d[:4], "little") for d in messages] == list(range(len(messages)))
    with open(out, "rb") as f:
        assert sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) == len(messages)


@pytest.mark.parametrize("tail", [bytes(291_431 - 8), b"\x42" + bytes(64)], ids=["zero-filled", "bad-opcode"])
def test_a_zero_filled_tail_or_an_invalid_opcode_ends_the_valid_part(tmp_path, tail):
    """What a power loss can leave: the file's length kept, its last blocks zeros (or garbage)."""
    path = tmp_path / "dive.mcap"
    reads = write_log(path)
    data = path.read_bytes()
    table, starts = chunk_table(path), chunk_starts(path)
    k = len(starts) // 2
    cut = data[:starts[k]]  # every record before chunk k, whole
    (tmp_path / "tail.mcap").write_bytes(cut + tail)
    report = recover(tmp_path / "tail.mcap", tmp_path / "out.mcap")
    assert report.kept_bytes == len(cut) and report.dropped_bytes == len(tail)
    if tail.strip(b"\0"):
        assert f"record at byte {len(cut)} has an invalid opcode 0x42" in report.stop_reason
    else:
        assert f"ends at byte {len(cut)} in {len(tail)} zero bytes" in report.stop_reason
    assert f"dropping the last {len(tail)} of {len(cut) + len(tail)} bytes" in report.lines()[0]
    raw = [d for topic, _, d, _ in read_valid(tmp_path / "out.mcap") if topic == "/gx3/raw"]
    assert raw == reads[:sum(c.get("/gx3/raw", 0) for _, c in table[:k])]


def test_recovered_logs_carry_message_indexes(tmp_path):
    """Every chunk of the output has its message indexes (what @mcap/core needs) and a full summary."""
    path = tmp_path / "dive.mcap"
    write_log(path)
    (tmp_path / "cut.mcap").write_bytes(path.read_bytes()[:-5000])
    recover(tmp_path / "cut.mcap", tmp_path / "out.mcap")
    with open(tmp_path / "out.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.chunk_indexes and all(c.message_index_offsets for c in summary.chunk_indexes)
    assert summary.statistics.message_count == sum(summary.statistics.channel_message_counts.values()) > 0


def test_scanner_handles_a_stream_not_starting_with_magic():
    from acq.log.reader import McapScanner

    scanner = McapScanner(io.BytesIO(b"garbage" * 5))
    assert list(scanner.items()) == [] and "magic" in scanner.problem
