"""Byte-level fault injection between an emulated device and its serial port.

A :class:`FaultInjector` sits on the device → host byte stream and damages it the way
cables, USB bridges and devices do: dropped bytes, flipped bits, bursts of garbage, stalls
(the device or bridge holds its output, then delivers it in one go), delivery jitter (each
output is delayed by a uniform random time, order kept, like USB polling) and device resets. It
records which bytes of the *original* stream it damaged, so a test can tell exactly which
frames should still arrive intact.

Faults are described by a :class:`FaultPlan`, also written as text for ``--faults``:
``drop=1e-3,flip=1e-3,garbage=0.5,stall=0.01,stall_s=0.1,jitter=0.01,reset=30,seed=1``.

:func:`uart_misread` is what a receiver set to the wrong speed makes of a byte stream (the
wrong-baud cabling fault; :mod:`acq.link.pty_device` applies it when the host's speed differs from
the emulator's).
"""

from __future__ import annotations

import dataclasses
from bisect import bisect_left
from dataclasses import dataclass, field

import numpy as np

from acq.errors import PolecalError

__all__ = ["FaultInjector", "FaultPlan", "uart_misread"]


@dataclass(frozen=True)
class FaultPlan:
    """What to inject. Probabilities are per byte (drop, flip) or per second (garbage, stall).

    drop : probability that a byte is lost. flip : probability that a byte has one bit
    flipped. garbage : garbage bursts per second (1–32 random bytes each). stall : stalls per
    second, each holding the output for ``stall_s`` seconds. jitter : each output chunk is
    delivered uniform(0, jitter) seconds late, never before an earlier one. reset : device
    times (s since start) at which the device resets. seed : random seed.
    """

    drop: float = 0.0
    flip: float = 0.0
    garbage: float = 0.0
    stall: float = 0.0
    stall_s: float = 0.1
    jitter: float = 0.0
    reset: tuple[float, ...] = field(default=())
    seed: int = 0

    @classmethod
    def parse(cls, text: str) -> FaultPlan:
        """Plan from ``key=value,…`` text; ``reset`` may repeat (``reset=10,reset=20``)."""
        if not text:
            return cls()
        values: dict = {}
        names = {f.name for f in dataclasses.fields(cls)}
        resets: list[float] = []
        for item in text.split(","):
            key, sep, raw = item.partition("=")
            key = key.strip()
            if not sep or key not in names:
                raise PolecalError(f"--faults: bad item {item!r} (known: {', '.join(sorted(names))})")
            try:
                number = float(raw)
            except ValueError:
                raise PolecalError(f"--faults: {key} needs a number, got {raw!r}") from None
            if number < 0:
                raise PolecalError(f"--faults: {key} must be ≥ 0, got {raw!r}")
            if key == "reset":
                resets.append(number)
            elif key == "seed":
                values[key] = int(number)
            else:
                if key in ("drop", "flip") and number > 1:
                    raise PolecalError(f"--faults: {key} is a probability per byte, got {raw!r}")
                values[key] = number
        return cls(reset=tuple(sorted(resets)), **values)

    @property
    def any(self) -> bool:
        return bool(self.drop or self.flip or self.garbage or self.stall or self.jitter or self.reset)


class FaultInjector:
    """Apply a :class:`FaultPlan` to successive output chunks of one device.

    ``damaged`` lists the offsets (in the original, undamaged stream) of every byte that was
    dropped or flipped; ``counts`` totals each kind of fault.
    """

    def __init__(self, plan: FaultPlan):
        self.plan = plan
        self._rng = np.random.default_rng(plan.seed)
        self._offset = 0
        self._stall_until = -np.inf
        self._held = bytearray()
        self._delayed: list[tuple[float, bytes]] = []  # (release time, bytes), for jitter
        self._last_now: float | None = None
        self._resets = list(plan.reset)
        self.damaged: list[int] = []
        self.counts = {"dropped": 0, "flipped": 0, "garbage_bytes": 0, "stalls": 0, "resets": 0}

    def due_resets(self, now_s: float) -> int:
        """How many scheduled device resets have come by ``now_s`` (each reported once)."""
        n = 0
        while self._resets and self._resets[0] <= now_s:
            self._resets.pop(0)
            n += 1
        self.counts["resets"] += n
        return n

    def apply(self, data: bytes, now_s: float) -> bytes:
        """The bytes the host receives at ``now_s`` for device output ``data``."""
        dt = 0.0 if self._last_now is None else max(0.0, now_s - self._last_now)
        self._last_now = now_s
        out = self._damage(data)
        if self.plan.garbage and self._rng.random() < self.plan.garbage * dt:
            burst = self._rng.integers(0, 256, int(self._rng.integers(1, 33)), dtype=np.uint8).tobytes()
            self.counts["garbage_bytes"] += len(burst)
            out = burst + out
        if self.plan.stall and now_s >= self._stall_until and self._rng.random() < self.plan.stall * dt:
            self._stall_until = now_s + self.plan.stall_s
            self.counts["stalls"] += 1
        if self.plan.jitter and out:
            release = now_s + self._rng.uniform(0.0, self.plan.jitter)
            if self._delayed:
                release = max(release, self._delayed[-1][0])
            self._delayed.append((release, out))
            out = b""
        while self._delayed and self._delayed[0][0] <= now_s:
            out += self._delayed.pop(0)[1]
        self._held += out
        if now_s < self._stall_until:
            return b""
        released, self._held = bytes(self._held), bytearray()
        return released

    def _damage(self, data: bytes) -> bytes:
        n = len(data)
        start = self._offset
        self._offset += n
        if n == 0 or not (self.plan.drop or self.plan.flip):
            return data
        buf = np.frombuffer(data, dtype=np.uint8).copy()
        flips = np.flatnonzero(self._rng.random(n) < self.plan.flip) if self.plan.flip else np.empty(0, int)
        if flips.size:
            buf[flips] ^= (1 << self._rng.integers(0, 8, flips.size)).astype(np.uint8)
        drops = np.flatnonzero(self._rng.random(n) < self.plan.drop) if self.plan.drop else np.empty(0, int)
        keep = np.ones(n, bool)
        keep[drops] = False
        self.counts["flipped"] += int(flips.size)
        self.counts["dropped"] += int(drops.size)
        self.damaged.extend((start + np.union1d(flips, drops)).tolist())
        return buf[keep].tobytes()


def uart_misread(data: bytes, line_baud: int, read_baud: int) -> bytes:
    """The bytes a UART receiving at ``read_baud`` gets from ``data`` sent at ``line_baud`` (8N1).

    The line carries each byte as a start bit (0), eight data bits LSB first and a stop bit (1),
    back to back, idle (1) before and after. The receiver waits for a falling edge, samples the
    middle of each of its own bit times, and takes the byte; a stop bit read as 0 is a framing
    error, which a Linux tty in raw mode (no ``IGNPAR``, no ``PARMRK``) delivers as a NUL byte.
    It then waits for the line to be high and for the next falling edge. So a faster receiver
    sees each line bit several times (bytes of runs of 0 and 1, many NULs); a slower one merges
    several line bytes into one.
    """
    if not data or line_baud == read_baud:
        return data
    frames = np.frombuffer(data, dtype=np.uint8)[:, None] >> np.arange(8) & 1
    bits = np.concatenate([np.zeros((len(data), 1), np.uint8), frames, np.ones((len(data), 1), np.uint8)], axis=1)
    line = np.concatenate([[1], bits.ravel(), [1]]).astype(np.uint8)
    n = len(line)
    falls = (np.flatnonzero((line[1:] == 0) & (line[:-1] == 1)) + 1).tolist()
    highs = np.flatnonzero(line == 1).tolist()
    ratio = line_baud / read_baud  # line bits per receiver bit
    offsets = [(k + 0.5) * ratio for k in range(1, 10)]
    weights = [1 << k for k in range(8)] + [0]
    levels = line.tolist()
    out = bytearray()
    i, n_falls = 0, len(falls)
    while i < n_falls:
        start = falls[i]
        got = [levels[j] if (j := int(start + o)) < n else 1 for o in offsets]
        resume = start + 9.5 * ratio
        if got[8]:
            out.append(sum(w for b, w in zip(got, weights, strict=True) if b))
        else:  # framing error: a NUL, then wait for the line to go high
            out.append(0)
            k = bisect_left(highs, int(resume))
            resume = highs[k] if k < len(highs) else n
        i = bisect_left(falls, resume, i + 1)
    return bytes(out)
