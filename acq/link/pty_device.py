"""Run a byte-level device emulator behind a pseudo-terminal.

The emulator is any object with ``receive(data: bytes, now_s: float)`` (bytes the host
wrote) and ``poll(now_s: float) -> bytes`` (bytes the device has sent by ``now_s``), and
optionally ``reset()`` and ``baud``. :class:`PtyDevice` pumps it from a thread, so any serial
program — ``polecal log``, pyserial, minicom — opens :attr:`PtyDevice.path` like a real port
and the live code path runs unchanged.

The stable :attr:`path` is a symbolic link to the current pty slave, like
``/dev/polecal/gx3`` made by udev. :meth:`unplug` closes the pty (the host's reads fail as on
a USB unplug) and removes the link; :meth:`replug` makes a new pty behind the same link.
If the host sets a baud rate different from the emulator's ``baud``, bytes are garbled
both ways as a UART at the wrong speed garbles them (:func:`acq.link.faults.uart_misread`: re-sampled
bits, framing errors read as NUL) — a pty itself ignores the speed.

A device does not wait for the host: what it sends while nobody reads is lost, but for what
buffers hold. Measured here (Linux 7.3, the kernel this suite runs on), a pty's slave queue
takes 20 KiB before the master's writes would block, and pyserial's ``open()`` flushes that
queue (``reset_input_buffer``), so a client never sees what was written before it opened.
A USB serial bridge holds less: Linux's ftdi_sio resets the chip (FIFOs included) when the
port opens (``ftdi_open``: ``FTDI_SIO_RESET_SIO``), cp210x purges both queues and disables the
UART when it closes (``cp210x_close``: ``CP210X_PURGE``, ``UART_DISABLE``); a bridge whose
driver does neither delivers at most what its chip FIFO held, a few hundred bytes to 4 KiB
(FT2232H: 4 KiB each way). So the emulator's output that the pty does not take waits in a
FIFO of ``fifo_bytes`` (4 KiB by default, newest bytes kept), delivered as soon as the host
reads — the backlog a logger meets when it opens a port that has been streaming. A serial
device server (socket buffers) can hold far more: give it a larger ``fifo_bytes``.
"""

from __future__ import annotations

import errno
import os
import tempfile
import termios
import threading
import time
import tty
from pathlib import Path

from acq.link.faults import FaultInjector, FaultPlan, uart_misread

__all__ = ["PtyDevice"]

_BAUD_CONSTANTS = {getattr(termios, f"B{b}"): b for b in (
    1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600) if hasattr(termios, f"B{b}")}
FIFO_BYTES = 4096  # a USB bridge's FIFO (module docstring); beyond it unread output is lost


class PtyDevice:
    """An emulator on a pseudo-terminal, reachable at :attr:`path`.

    Parameters
    ----------
    emulator : object with ``receive``/``poll`` (see module docstring).
    name : short device name, used for the link (``<link_dir>/<name>``).
    faults : FaultPlan applied to the device → host stream, or None.
    period_s : pump period (s); output is released at most this late.
    time_offset_s : emulator time at start (``now_s`` passed to the emulator is
        ``time_offset_s`` + seconds since :meth:`start`).
    speed : emulator seconds per wall second (replay faster than real time).
    link_dir : folder for the stable link (default: a fresh temporary folder).
    record : keep a copy of everything the emulator sent, before faults, in :attr:`sent`
        (with the emulator time of each chunk in :attr:`sent_times`) — the truth a test
        compares a log against.
    fifo_bytes : output held while the pty does not take it (module docstring); the oldest
        beyond it is lost and counted in :attr:`bytes_lost`.
    """

    def __init__(self, emulator, name: str, *, faults: FaultPlan | None = None, period_s: float = 0.002,
                 time_offset_s: float = 0.0, speed: float = 1.0, link_dir: str | os.PathLike | None = None,
                 record: bool = False, fifo_bytes: int = FIFO_BYTES):
        self.emulator = emulator
        self.fifo_bytes = fifo_bytes
        self.name = name
        self.injector = FaultInjector(faults) if faults is not None and faults.any else None
        self.period_s = period_s
        self.time_offset_s = time_offset_s
        self.speed = speed
        self._own_dir = link_dir is None
        self.link_dir = Path(link_dir) if link_dir is not None else Path(tempfile.mkdtemp(prefix="polecal-pty-"))
        self.link_dir.mkdir(parents=True, exist_ok=True)
        self.path = str(self.link_dir / name)
        self.bytes_sent = 0
        self.bytes_lost = 0
        self.record = record
        self.sent = bytearray()
        self.sent_times: list[tuple[int, float]] = []  # (offset in sent, emulator time)
        self._master: int | None = None
        self._slave: int | None = None
        self._pending = bytearray()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t_start = 0.0

    # -- life cycle -------------------------------------------------------------------------
    def start(self) -> PtyDevice:
        self._t_start = time.monotonic()
        self._open_pty()
        self._thread = threading.Thread(target=self._run, name=f"pty-{self.name}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self._lock:
            self._close_pty()
        if self._own_dir:
            try:
                self.link_dir.rmdir()
            except OSError:
                pass

    def __enter__(self) -> PtyDevice:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def now_s(self) -> float:
        """Emulator time now (s)."""
        return self.time_offset_s + (time.monotonic() - self._t_start) * self.speed

    def host_time_of(self, t_emulator_s):
        """Host monotonic time (s) at which the emulator's clock reads ``t_emulator_s``."""
        return self._t_start + (t_emulator_s - self.time_offset_s) / self.speed

    # -- hot plug ---------------------------------------------------------------------------
    def unplug(self) -> None:
        """Close the pty and remove the link: the host sees the device vanish."""
        with self._lock:
            self._close_pty()

    def replug(self) -> None:
        """Make a new pty behind the same link, as a device plugged back in."""
        with self._lock:
            if self._master is None:
                self._open_pty()

    @property
    def plugged(self) -> bool:
        return self._master is not None

    # -- internals --------------------------------------------------------------------------
    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        attrs = termios.tcgetattr(slave)
        baud = getattr(self.emulator, "baud", None) or 115200
        constant = next((c for c, b in _BAUD_CONSTANTS.items() if b == baud), termios.B115200)
        attrs[4] = attrs[5] = constant
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        tmp = self.path + ".tmp"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.path)
        self._pending.clear()

    def _close_pty(self) -> None:
        if os.path.lexists(self.path):
            os.unlink(self.path)
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None

    def _host_baud(self) -> int | None:
        try:
            return _BAUD_CONSTANTS.get(termios.tcgetattr(self._slave)[5])
        except (termios.error, OSError, TypeError):
            return None


    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                if self._master is not None:
                    self._pump_once(self.now_s())
            time.sleep(self.period_s)

    def _pump_once(self, now: float) -> None:
        emu_baud = getattr(self.emulator, "baud", None)
        host_baud = self._host_baud()
        mismatch = emu_baud is not None and host_baud is not None and emu_baud != host_baud
        try:
            incoming = os.read(self._master, 65536)
        except BlockingIOError:
            incoming = b""
        except OSError as exc:  # EIO: no process has the slave open; nothing to read
            if exc.errno != errno.EIO:
                raise
            incoming = b""
        if incoming:
            self.emulator.receive(uart_misread(incoming, host_baud, emu_baud) if mismatch else incoming, now)
        if self.injector is not None and self.injector.due_resets(now) and hasattr(self.emulator, "reset"):
            self.emulator.reset()
        out = self.emulator.poll(now)
        if self.record and out:
            self.sent_times.append((len(self.sent), now))
            self.sent += out
        if self.injector is not None:
            out = self.injector.apply(out, now)
        if mismatch:
            out = uart_misread(out, emu_baud, host_baud)
        self._pending += out
        if len(self._pending) > self.fifo_bytes:
            lost = len(self._pending) - self.fifo_bytes
            del self._pending[:lost]
            self.bytes_lost += lost
        if self._pending:
            try:
                written = os.write(self._master, self._pending)
            except BlockingIOError:
                written = 0
            except OSError as exc:
                if exc.errno != errno.EIO:
                    raise
                written = 0
            del self._pending[:written]
            self.bytes_sent += written
