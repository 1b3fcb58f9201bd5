"""Every kind of polecal log read with @mcap/core, the TypeScript reader Foxglove and Lichtblick use.

tests/js/read_mcap.mjs (its packages pinned in tests/js/package-lock.json, installed by
``.ci/run`` with ``npm ci --prefix tests/js``) reads each file whole in log-time order, each
topic by itself, from the middle of the log on, and one topic over one second from there,
checking the chunk CRCs. What it returns must be what the Python mcap library reads from the
same file: per topic the count and a digest of the message bytes. A file without message
indexes — what polecal wrote before — must be refused, as Foxglove refused it. Skips only when
``node`` is not installed.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from tests.log_kinds import every_log, log_kinds_root
from tests.paths import TESTS_DIR

JS = TESTS_DIR / "js"
NODE = shutil.which("node")

pytestmark = pytest.mark.skipif(NODE is None, reason="node is not installed: @mcap/core cannot be run")


@pytest.fixture(scope="module")
def read_with_mcap_core():
    if not (JS / "node_modules" / "@mcap" / "core").is_dir():
        pytest.fail(f"@mcap/core is not installed in {JS}: run `npm ci --prefix tests/js` (as .ci/run does)")

    def run(paths: list[Path]) -> list[dict]:
        done = subprocess.run([NODE, str(JS / "read_mcap.mjs"), *map(str, paths)], capture_output=True, text=True,
                              timeout=120, cwd=JS)
        assert done.returncode == 0, done.stderr
        return [json.loads(line) for line in done.stdout.splitlines()]

    return run


def python_view(path: Path) -> dict:
    """Per topic: count and sha256 of the data in (log time, sequence) order — by the Python mcap reader."""
    by_topic: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for _, channel, message in reader.iter_messages(log_time_order=False):
            by_topic.setdefault(channel.topic, []).append((message.log_time, message.sequence, message.data))
    out = {}
    for topic, rows in by_topic.items():
        rows.sort(key=lambda r: (r[0], r[1]))
        digest = hashlib.sha256(b"".join(data for *_, data in rows)).hexdigest()
        out[topic] = {"count": len(rows), "sha256": digest, "times": [t for t, *_ in rows]}
    return out


@pytest.mark.parametrize("kind", ["logger", "logger_split", "simulate", "fuse", "recover"])
def test_mcap_core_reads_every_log_whole_and_seeks_by_time_and_topic(tmp_path_factory, read_with_mcap_core, kind):
    paths = every_log(log_kinds_root(tmp_path_factory))[kind]
    for report, path in zip(read_with_mcap_core(paths), paths, strict=True):
        assert "error" not in report, f"@mcap/core refused {path.name}: {report.get('error')}"
        truth = python_view(path)
        assert report["chunks"] > 0 and report["chunksWithMessageIndexes"] == report["chunks"]
        assert report["ordered"]
        strip = {t: {"count": v["count"], "sha256": v["sha256"]} for t, v in truth.items()}
        assert report["whole"] == strip and report["single"] == strip
        assert report["messageCount"] == sum(v["count"] for v in truth.values())
        with open(path, "rb") as f:  # the Python reader's topic-filtered reads too (mcap < 1.4 gave none here)
            reader = make_reader(f)
            assert {t: sum(1 for _ in reader.iter_messages(topics=[t])) for t in truth} == {
                t: v["count"] for t, v in truth.items()}
        mid = int(report["seek"]["startTime"])
        assert report["seek"]["allAfter"]
        assert report["seek"]["count"] == sum(sum(t >= mid for t in v["times"]) for v in truth.values())
        window = report["seekTopic"]
        lo, hi = int(window["startTime"]), int(window["endTime"])
        assert window["inside"] and window["count"] == sum(lo <= t <= hi for t in truth[window["topic"]]["times"])
        assert window["count"] > 0 or kind == "logger_split"


def test_mcap_core_refuses_a_log_without_message_indexes(tmp_path, read_with_mcap_core):
    """The control: written as polecal wrote logs before (chunk index only), @mcap/core fails on it."""
    path = tmp_path / "old.mcap"
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD,
                        index_types=IndexType.CHUNK | IndexType.ATTACHMENT | IndexType.METADATA)
        writer.start(profile="polecal")
        channel = writer.register_channel("/gx3/raw", "application/octet-stream", 0)
        for i in range(100):
            writer.add_message(channel, 1_000 + i, bytes([i]) * 10, 1_000 + i, i)
        writer.finish()
    (report,) = read_with_mcap_core([path])
    assert "message indexes" in report.get("error", "")
