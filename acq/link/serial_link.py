"""Serial links: open a device by path or pyserial URL, read with bounded latency, reconnect.

A :class:`SerialLink` is the only way polecal reaches a device (STYLE.md §"What polecal takes"
item 3): ``serial.serial_for_url`` opens real ports, pseudo-terminals, ``loop://`` and
``socket://`` alike. When the device disappears — pyserial raises ``SerialException``,
``OSError`` or ``termios.error`` on unplug, or a read returns nothing although the port
said it was readable — the link closes, reports a ``disconnect`` event and retries with
exponential back-off; on return it reports ``connect`` and calls ``on_connect`` so the
session can re-configure the device. :meth:`SerialLink.reconnect` does the same on request.

Thread safety: one lock serialises opening, closing, reading and writing, so another thread
may call :meth:`SerialLink.reconnect` while the owner reads — the port is never closed under a
read in progress. Callbacks run in the thread that (re)opened the link.
"""

from __future__ import annotations

import errno
import os
import select
import termios
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import serial

from acq.errors import DeviceError

__all__ = ["LinkEvent", "SerialLink", "autodetect_baud", "open_error_message"]

LINK_ERRORS = (serial.SerialException, OSError, termios.error, ValueError)
COMMON_BAUDS = (115200, 230400, 460800, 921600, 57600, 38400, 19200, 9600)


@dataclass(frozen=True)
class LinkEvent:
    """Something that happened to a link: ``kind`` is connect, disconnect or open_failed."""

    kind: str
    url: str
    detail: str = ""
    host_time_s: float = 0.0


def open_error_message(url: str, exc: BaseException) -> str:
    """One line that says why ``url`` could not be opened and what to do."""
    err = getattr(exc, "errno", None)
    text = str(exc)
    if err == errno.ENOENT or "No such file" in text or "could not open port" in text and "[Errno 2]" in text:
        return f"{url}: no such device (is it plugged in? check the path or the udev link)"
    if err == errno.EACCES or "Permission denied" in text or "[Errno 13]" in text:
        return f"{url}: permission denied (add yourself to the dialout group, or install polecal's udev rules)"
    if err in (errno.EBUSY, errno.EAGAIN) or "exclusively lock" in text or "busy" in text.lower():
        return f"{url}: port is busy (another program has it open)"
    if isinstance(exc, ValueError):
        return f"{url}: invalid port settings ({text})"
    return f"{url}: cannot open ({text})"


class SerialLink:
    """A reconnecting byte transport to one device.

    Parameters
    ----------
    url : device path (``/dev/ttyUSB0``, ``/dev/polecal/gx3``) or pyserial URL.
    baud : line speed (bit/s).
    read_timeout_s : longest a :meth:`read` blocks when no byte arrives (bounded latency).
    quiet_s : on POSIX ports, a read goes on until no byte has come for this long (s);
        ``max_read_s`` bounds it.
    backoff_s : (first, longest) pause between reconnection attempts (s), doubling.
    on_event : called with each :class:`LinkEvent`.
    on_connect : called with the link after every (re)connection, e.g. to configure the device.
    clock : monotonic host clock (s).
    """

    def __init__(self, url: str, baud: int = 115200, *, read_timeout_s: float = 0.01,
                 quiet_s: float = 0.0, max_read_s: float = 0.05,
                 backoff_s: tuple[float, float] = (0.05, 1.0),
                 on_event: Callable[[LinkEvent], None] | None = None,
                 on_connect: Callable[[SerialLink], None] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.url = url
        self.baud = baud
        self.read_timeout_s = read_timeout_s
        self.quiet_s = quiet_s
        self.max_read_s = max_read_s
        self.backoff_s = backoff_s
        self.on_event = on_event
        self.on_connect = on_connect
        self.clock = clock
        self.port: serial.SerialBase | None = None
        self.connects = 0
        self.disconnects = 0
        self._next_try = 0.0
        self._pause = backoff_s[0]
        self._lock = threading.RLock()

    # -- opening ----------------------------------------------------------------------------
    def open(self) -> None:
        """Open now or raise :class:`DeviceError` with a message that names the problem."""
        with self._lock:
            try:
                self._open_port()
            except LINK_ERRORS as exc:
                raise DeviceError(open_error_message(self.url, exc)) from None
            self._connected()

    def _open_port(self) -> None:
        port = serial.serial_for_url(self.url, do_not_open=True, baudrate=self.baud,
                                     timeout=self.read_timeout_s, write_timeout=1.0)
        if hasattr(port, "exclusive"):
            try:
                port.exclusive = True
            except (ValueError, AttributeError):  # URL handlers without locking
                pass
        port.open()
        self.port = port

    def _connected(self) -> None:
        self.connects += 1
        self._pause = self.backoff_s[0]
        self._emit("connect", f"{self.baud} baud")
        if self.on_connect is not None:
            self.on_connect(self)

    @property
    def is_open(self) -> bool:
        return self.port is not None

    def ensure_open(self) -> bool:
        """Try to (re)open if closed and the back-off allows; True when the link is open."""
        if self.port is not None:
            return True
        with self._lock:
            return self._try_open(self.clock())

    def reconnect(self) -> bool:
        """Close (reporting ``disconnect``) and reopen now, ignoring the back-off; True when open.

        Like a reconnection after an unplug, a successful reopen reports ``connect`` and calls
        ``on_connect``; a failed one reports ``open_failed`` and later attempts follow the
        back-off from its first step. Safe to call from another thread than the reader's.
        """
        with self._lock:
            if self.port is not None:
                self.close()
                self.disconnects += 1
                self._emit("disconnect", "reconnect requested")
            self._pause = self.backoff_s[0]
            self._next_try = 0.0
            return self._try_open(self.clock())

    def _try_open(self, now: float) -> bool:
        if self.port is not None:
            return True
        if now < self._next_try:
            return False
        try:
            self._open_port()
        except LINK_ERRORS as exc:
            self._next_try = now + self._pause
            self._pause = min(self._pause * 2.0, self.backoff_s[1])
            self._emit("open_failed", open_error_message(self.url, exc))
            return False
        try:
            self._connected()
        except (*LINK_ERRORS, DeviceError) as exc:  # vanished again, or did not answer its configuration
            self._lost(exc)
            return False
        return True

    # -- I/O --------------------------------------------------------------------------------
    def read(self, max_bytes: int = 65536, timeout_s: float | None = None, gather_s: float = 0.0) -> bytes:
        """Bytes received, waiting at most ``timeout_s`` for the first; b"" when closed or lost.

        ``timeout_s`` defaults to ``read_timeout_s`` (ports without a file descriptor, such as
        ``loop://``, always wait ``read_timeout_s``). The caller stamps a read when it returns,
        so its latency is never negative.

        ``gather_s`` (POSIX ports with ``quiet_s``): after the first bytes, sleep this long,
        take what came meanwhile, wait for the next new bytes, and only then watch for the
        quiet line — so one read holds several frames for a few wake-ups instead of one per
        piece the driver hands over (each costs tens of µs of CPU). The read still ends only on
        a quiet line that followed bytes it saw arrive, so its *last* frame is stamped
        ``quiet_s`` after it came, exactly as without gathering; the earlier frames of the read
        sit above the latency floor, where the clock discipline's lower envelope (DESIGN.md §4)
        ignores them. What gathering costs is the number of floor candidates — one per read —
        so the caller should gather only on a link whose latency is tight (see
        :mod:`acq.record.recorder`). A read never ends after a fixed wait: that would stamp its last
        frame with a random delay.
        """
        with self._lock:
            if self.port is None:
                return b""
            fd = getattr(self.port, "fd", None)
            if fd is not None:
                return self._read_fd(fd, max_bytes, self.read_timeout_s if timeout_s is None else timeout_s,
                                     gather_s)
            return self._read_pyserial(max_bytes)

    def _read_pyserial(self, max_bytes: int) -> bytes:
        """Any pyserial port (URL handlers included): the first byte, then what is waiting."""
        try:
            first = self.port.read(1)
            if not first:
                return b""
            waiting = self.port.in_waiting
            return first + self.port.read(min(waiting, max_bytes - 1)) if waiting else first
        except LINK_ERRORS as exc:
            self._lost(exc)
            return b""

    def _read_fd(self, fd: int, max_bytes: int, timeout_s: float, gather_s: float) -> bytes:
        """The POSIX fast path: select and read until the line is quiet for ``quiet_s``.

        A read ends ``quiet_s`` after the last byte (or after ``max_read_s``), so one read
        holds a whole frame or burst while its stamp is late by about ``quiet_s`` — a
        near-constant delay, which the lower envelope of DESIGN.md §4 absorbs, unlike a
        fixed wait, whose delay is random for each frame.
        """
        try:
            if not select.select((fd,), (), (), timeout_s)[0]:
                return b""
            data = _read_some(fd, max_bytes)
            quiet = self.quiet_s
            if quiet:
                if gather_s > 0.0 and len(data) < max_bytes:
                    data += self._gather(fd, max_bytes - len(data), gather_s)
                deadline = time.monotonic() + self.max_read_s
                while len(data) < max_bytes and select.select((fd,), (), (), quiet)[0]:
                    data += _read_some(fd, max_bytes - len(data))
                    if time.monotonic() >= deadline:
                        break
        except (*LINK_ERRORS, OSError) as exc:
            self._lost(exc)
            return b""
        return data

    def _gather(self, fd: int, max_bytes: int, gather_s: float) -> bytes:
        """Sleep ``gather_s``, take what came meanwhile, then wait (≤ ``max_read_s``) for new bytes.

        The wait makes the quiet-line loop that follows see the read's last frame arrive — the
        rest of a frame in progress, or the next frame when the sleep ended between frames — so
        that a gathered read's last frame is stamped as promptly as an ungathered read's.
        """
        time.sleep(gather_s)
        got = _read_some(fd, max_bytes) if select.select((fd,), (), (), 0.0)[0] else b""
        if len(got) < max_bytes and select.select((fd,), (), (), self.max_read_s)[0]:
            got += _read_some(fd, max_bytes - len(got))
        return got

    def write(self, data: bytes) -> None:
        """Send bytes; a lost device raises :class:`DeviceError` (and the link reconnects later)."""
        with self._lock:
            if self.port is None:
                raise DeviceError(f"{self.url}: not connected")
            try:
                self.port.write(data)
                self.port.flush()
            except LINK_ERRORS as exc:
                self._lost(exc)
                raise DeviceError(f"{self.url}: write failed ({exc})") from None

    def reset_input(self) -> None:
        """Discard bytes received but not yet read."""
        with self._lock:
            if self.port is not None:
                try:
                    self.port.reset_input_buffer()
                except LINK_ERRORS as exc:
                    self._lost(exc)

    def set_baud(self, baud: int) -> None:
        """Change the line speed of the open port (and of later reconnections)."""
        with self._lock:
            self.baud = baud
            if self.port is not None:
                try:
                    self.port.baudrate = baud
                except LINK_ERRORS as exc:
                    self._lost(exc)

    def close(self) -> None:
        with self._lock:
            if self.port is not None:
                try:
                    self.port.close()
                except LINK_ERRORS:
                    pass
                self.port = None

    def _lost(self, exc: BaseException) -> None:
        self.close()
        self.disconnects += 1
        self._next_try = self.clock() + self._pause
        self._emit("disconnect", str(exc) or type(exc).__name__)

    def _emit(self, kind: str, detail: str) -> None:
        if self.on_event is not None:
            self.on_event(LinkEvent(kind, self.url, detail, self.clock()))

    def __enter__(self) -> SerialLink:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _read_some(fd: int, max_bytes: int) -> bytes:
    """``os.read`` of a descriptor that select reported readable; empty means the device went away."""
    data = os.read(fd, max_bytes)
    if not data:  # readable but empty: the device went away (as pyserial reports it)
        raise serial.SerialException("device reports readiness to read but returned no data")
    return data


def autodetect_baud(url: str, looks_valid: Callable[[bytes], bool], *, probe: bytes = b"",
                    candidates: tuple[int, ...] = COMMON_BAUDS, listen_s: float = 0.5) -> int:
    """The first baud of ``candidates`` at which the device's bytes look valid.

    At each speed the port is opened, ``probe`` is sent (e.g. a query the device answers;
    empty for listen-only devices), and what arrives within ``listen_s`` is passed to
    ``looks_valid`` (typically: a framer finds at least one frame with a good checksum).
    """
    for baud in candidates:
        link = SerialLink(url, baud, read_timeout_s=0.02)
        link.open()
        try:
            link.reset_input()
            if probe:
                link.write(probe)
            got = bytearray()
            end = time.monotonic() + listen_s
            while time.monotonic() < end:
                got += link.read()
                if looks_valid(bytes(got)):
                    return baud
        finally:
            link.close()
    raise DeviceError(f"{url}: no valid data at any of {', '.join(map(str, candidates))} baud")

