"""Framers whose buffer is viewed from elsewhere keep working.

The GX3, Std Bin and Nortek framers decode runs of frames through numpy views of their byte
buffer. Any thread that holds the decoding function's frame holds those views — Dask's
statistical profiler does, and a debugger or a traceback can — and a bytearray with a live view
cannot be resized: an in-place ``+=`` or ``del buf[:n]`` then raises ``BufferError: Existing
exports of data`` in the middle of a campaign. Here a profile hook keeps every frame of the
framer's own functions alive, as such a thread does, while a real stream is fed in chunks.
"""

from __future__ import annotations

import sys
from contextlib import contextmanager

import pytest

from acq.gx3.framer import Gx3Framer
from acq.nortek.framer import NortekFramer
from acq.phins.stdbin_framer import StdbinFramer
from tests.acq.device.test_gx3_streams import cc_stream
from tests.paths import TEST_DATA


@contextmanager
def frames_kept_alive(module: str):
    """Keep every returned frame of functions of ``module`` (and their locals) referenced."""
    kept = []

    def hook(frame, event, arg):
        if event == "return" and frame.f_globals.get("__name__") == module:
            kept.append(frame)

    sys.setprofile(hook)
    try:
        yield kept
    finally:
        sys.setprofile(None)


def feed_in_chunks(framer, data: bytes, chunk: int) -> list:
    return [f for i in range(0, len(data), chunk) for f in framer.feed(data[i:i + chunk])]


@pytest.mark.parametrize(("make", "data"), [
    (Gx3Framer, lambda: cc_stream(400, seed=2)),
    (StdbinFramer, lambda: (TEST_DATA / "stdbin" / "log_STDBIN_V3.log").read_bytes()),
    (NortekFramer, lambda: (TEST_DATA / "nortek" / "vector_burst_mode01.VEC").read_bytes()),
], ids=["gx3", "stdbin", "nortek"])
def test_a_framer_keeps_framing_while_views_of_its_buffer_are_held(make, data):
    stream = data()
    expected = [(f.offset, f.raw) for f in feed_in_chunks(make(), stream, 1 << 20)]
    framer = make()
    with frames_kept_alive(make.__module__) as kept:
        got = feed_in_chunks(framer, stream, 4096 + 37)
    assert kept  # the hook did hold the framer's frames
    assert [(f.offset, f.raw) for f in got] == expected and len(expected) > 10
