"""The live view: a Foxglove WebSocket client on loopback receives what the log gets.

The client here is the ``websockets`` package speaking the Foxglove WebSocket protocol by hand
(https://github.com/foxglove/ws-protocol, docs/spec.md): it offers the subprotocols
``foxglove.websocket.v1`` and ``foxglove.sdk.v1`` (the name foxglove-sdk's server answers to:
the same protocol, renamed), reads ``serverInfo`` and ``advertise`` (text), subscribes to
channels by id and takes the binary ``messageData`` frames (opcode 0x01, subscription id u32,
log time u64 ns, payload; little-endian). The server is the real one of ``polecal log`` and
the deck (:class:`acq.record.foxglove_live.LiveServer`) on the real recorders and emulated devices on
pseudo-terminals; the truth is the log the same session wrote.
"""

from __future__ import annotations

import asyncio
import json
import struct
import threading
import time

import pytest

from acq.log.reader import iter_messages
from acq.record.foxglove_live import LiveServer, device_topics, parse_address
from polecal.cli import main
from polecal.mock_devices import MockDevices
from tests.polecal.deck.test_deck_fine import stdbin_app, swinging_sim

websockets = pytest.importorskip("websockets")

SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
MESSAGE_DATA = struct.Struct("<BIQ")  # opcode 0x01, subscription id, log time (ns)


async def subscribe_and_collect(url: str, topics: set[str], want: dict[str, int], timeout_s: float) -> dict:
    """Connect to ``url``, subscribe to ``topics`` as they are advertised, and collect
    ``(log_time_ns, payload)`` per topic until each topic of ``want`` has that many messages (or
    the time is up)."""
    got: dict[str, list] = {t: [] for t in topics}
    by_subscription: dict[int, str] = {}
    deadline = time.monotonic() + timeout_s
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        info = json.loads(await asyncio.wait_for(ws.recv(), 5.0))
        assert info["op"] == "serverInfo" and info["name"] == "polecal"
        while time.monotonic() < deadline and any(len(got[t]) < n for t, n in want.items()):
            try:
                frame = await asyncio.wait_for(ws.recv(), max(deadline - time.monotonic(), 0.01))
            except (TimeoutError, websockets.ConnectionClosed):  # time is up, or the command ended
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                assert msg["op"] != "status" or msg["level"] == 0, msg  # e.g. "Unknown channel ID"
                if msg["op"] == "advertise":
                    subs = []
                    for channel in msg["channels"]:
                        if channel["topic"] in topics:
                            assert channel["encoding"] == "json" and channel["schemaEncoding"] == "jsonschema"
                            by_subscription[channel["id"]] = channel["topic"]
                            subs.append({"id": channel["id"], "channelId": channel["id"]})
                    if subs:
                        try:
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        except websockets.ConnectionClosed:  # the command ended meanwhile
                            break
                continue
            opcode, sub, log_time = MESSAGE_DATA.unpack_from(frame)
            assert opcode == 0x01
            got[by_subscription[sub]].append((log_time, bytes(frame[MESSAGE_DATA.size:])))
    return got


def logged(path, topics) -> dict[str, set]:
    out: dict[str, set] = {t: set() for t in topics}
    for m in iter_messages(path, topics):
        out[m.channel.topic].add((m.log_time, m.data))
    return out


# the deck's fusion thread once wrote into the log after the logging run had closed it
@pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")
def test_the_deck_serves_imu_and_live_fusion_equal_to_its_log(tmp_path):
    sim = swinging_sim(14.0)
    topics = {"/gx3/imu", "/fusion/motion", "/tf", "/gx3/clock"}
    with MockDevices(sim, phins_protocol="stdbin") as mock, LiveServer(port=0) as live:
        app = stdbin_app(mock, tmp_path)
        session = app.session
        session.live = live
        live.advertise(device_topics([(s.kind, s.name) for s in session.specs], fusion=True))
        app.start_fusion()
        worker = threading.Thread(target=session.run, daemon=True)
        worker.start()
        try:
            got = asyncio.run(subscribe_and_collect(live.url, topics, {"/gx3/imu": 200, "/fusion/motion": 200},
                                                    timeout_s=10.0))
        finally:
            session.stop()
            worker.join(15.0)
    assert not session.error
    log = logged(session.paths[-1], topics)
    for topic in ("/gx3/imu", "/fusion/motion"):
        assert len(got[topic]) >= 200, (topic, len(got[topic]))
        assert set(got[topic]) <= log[topic], topic  # the same bytes at the same log times
        assert [t for t, _ in got[topic]] == sorted(t for t, _ in got[topic])
    assert got["/tf"] and set(got["/tf"]) <= log["/tf"]
    motion = json.loads(got["/fusion/motion"][-1][1])
    assert {"dv_b_mps", "v_adv_ned_mps", "flex_tilt_rad"} <= set(motion)


def test_polecal_log_foxglove_serves_the_decoded_samples(tmp_path):
    """``polecal log --foxglove 127.0.0.1:PORT``: the command as a user runs it."""
    probe = LiveServer(port=0)  # a free port for the command
    port = probe.port
    probe.close()
    out = tmp_path / "dive.mcap"
    topics = {"/gx3/imu", "/phins/nav", "/gx3/log"}
    result = {}
    client = threading.Thread(target=lambda: result.setdefault(
        "got", asyncio.run(_connect_when_up(f"ws://127.0.0.1:{port}", topics))))
    with MockDevices.from_scenario("dive", 30, 2) as mock:
        client.start()  # the command runs in the main thread: it installs its signal handlers
        code = main(["log", "--gx3", mock.paths["gx3"], "--phins", mock.paths["phins"], "--out", str(out),
                     "--duration", "6", "--foxglove", f"127.0.0.1:{port}"])
        client.join(30.0)
    assert code == 0
    got = result["got"]
    log = logged(out, topics)
    for topic in ("/gx3/imu", "/phins/nav"):
        assert len(got[topic]) >= 20 and set(got[topic]) <= log[topic], topic


async def _connect_when_up(url, topics):
    for _ in range(100):
        try:
            return await subscribe_and_collect(url, topics, {"/gx3/imu": 100, "/phins/nav": 30}, timeout_s=8.0)
        except OSError:
            await asyncio.sleep(0.05)
    raise AssertionError(f"no server at {url}")


def test_addresses():
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    for bad in ("port", "1:2:x", "70000"):
        with pytest.raises(ValueError, match="--foxglove"):
            parse_address(bad)


def test_a_busy_port_is_a_clear_error(capsys, tmp_path):
    with LiveServer(port=0) as taken:
        code = main(["log", "--gx3", "/dev/null", "--out", str(tmp_path / "x.mcap"),
                     "--foxglove", f"127.0.0.1:{taken.port}"])
    assert code != 0
    err = capsys.readouterr().err
    assert "Foxglove live view" in err and str(taken.port) in err and "Traceback" not in err
    assert not (tmp_path / "x.mcap").exists()
