"""PHINS status words → named flags (shared by the NMEA and the Std Bin decoders).

Bit names follow /work/shared/reference/phins.md §1.7 and §1.3 (sources there: iXblue's
StdBin decoder, WHOI DSL, Rock). Bit 0 is the least significant bit of a 32-bit word.

==========================  =======================================  ===========================
word                        NMEA                                     Std Bin
==========================  =======================================  ===========================
INS algorithm status 1, 2   ``$PIXSE,ALGSTS,<word1>,<word2>``        block 15, words 1–2
INS system status 1, 2      ``$PIXSE,STATUS,<word1>,<word2>``        block 16, words 1–2
INS user status             ``$PHINF,<word>`` (also ``$AIPOV``)      block 17
high-level status           ``$PIXSE,HT_STS,<word>``                 — (NMEA only; it is *not*
                                                                     the user status, §1.3)
==========================  =======================================  ===========================

A set bit with no published name decodes to ``"<TABLE>_BIT<n>"`` (e.g. ``"SYSTEM2_BIT13"``), so no
information is lost. Where the sources disagree on a name the neutral name is used and the
docstring of the table says so.

>>> algo_flags(0x00000045, 0x00004000)
('NAVIGATION', 'FINE_ALIGNMENT', 'ZERO_ALTITUDE', 'ALTITUDE_WAITING')
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from types import MappingProxyType

__all__ = [
    "ALGO_WORD1",
    "ALGO_WORD2",
    "HIGH_LEVEL",
    "SYSTEM_WORD1",
    "SYSTEM_WORD2",
    "USER",
    "BitTable",
    "algo_flags",
    "decode_bits",
    "encode_bits",
    "high_level_flags",
    "system_flags",
    "user_flags",
]


class BitTable:
    """Names of the bits of one 32-bit status word: ``name`` (for unnamed bits), bit → flag name."""

    __slots__ = ("name", "bits", "_by_name", "_by_byte")

    def __init__(self, name: str, bits: Mapping[int, str]):
        if any(not 0 <= b < 32 for b in bits):
            raise ValueError(f"{name}: bit numbers must be 0..31")
        self.name = name
        self.bits = MappingProxyType(dict(sorted(bits.items())))
        self._by_name = {v: k for k, v in self.bits.items()} | {f"{name}_BIT{b}": b for b in range(32)}
        self._by_byte: tuple[tuple[tuple[str, ...], ...], ...] | None = None

    def byte_flags(self) -> tuple[tuple[tuple[str, ...], ...], ...]:
        """Per byte k of a word (0 = least significant) and value v, the names of the flags v sets,
        for :func:`decode_bits`; built at first use (the six tables take 7 ms, which every command
        importing this module paid at start-up)."""
        if self._by_byte is None:
            self._by_byte = tuple(tuple(tuple(self.flag(8 * k + b) for b in range(8) if v >> b & 1)
                                        for v in range(256)) for k in range(4))
        return self._by_byte

    def flag(self, bit: int) -> str:
        """Name of ``bit`` (published name, else ``<name>_BIT<bit>``)."""
        return self.bits.get(bit) or f"{self.name}_BIT{bit}"

    def bit(self, flag: str) -> int:
        """Bit number of flag ``flag``; :class:`KeyError` naming the table if unknown."""
        try:
            return self._by_name[flag]
        except KeyError:
            raise KeyError(f"{self.name} status has no flag {flag!r}") from None

    def __repr__(self) -> str:
        return f"BitTable({self.name!r}, {len(self.bits)} named bits)"


def _seq(first: int, names: Iterable[str]) -> dict[int, str]:
    return {first + i: n for i, n in enumerate(names)}


def _rvwr(first: int, sensor: str) -> dict[int, str]:
    """Four consecutive bits ``<sensor>_RECEIVED, _VALID, _WAITING, _REJECTED``."""
    return _seq(first, (f"{sensor}_{s}" for s in ("RECEIVED", "VALID", "WAITING", "REJECTED")))


#: INS algorithm status, word 1 (bits 0–31 of ALGSTS / Std Bin block 15).
ALGO_WORD1 = BitTable("ALGO1", {
    0: "NAVIGATION", 1: "ALIGNMENT", 2: "FINE_ALIGNMENT", 3: "DEAD_RECKONING",
    4: "GPS_ALTITUDE", 5: "DEPTH_SENSOR_ALTITUDE", 6: "ZERO_ALTITUDE", 7: "HYDRO_ALTITUDE",
    **_rvwr(8, "LOG"), **_rvwr(12, "GPS"), **_rvwr(16, "USBL"), **_rvwr(20, "DEPTH"), **_rvwr(24, "LBL"),
    28: "ALTITUDE_SATURATION", 29: "SPEED_SATURATION", 30: "INTERPOLATION_MISSED",
    31: "HEAVE_INITIALISATION",
})

#: INS algorithm status, word 2 (bits 32–63 of ALGSTS / Std Bin block 15).
ALGO_WORD2 = BitTable("ALGO2", {
    **_rvwr(0, "WATER_TRACK"), **_rvwr(4, "GPS2"), **_rvwr(12, "ALTITUDE"),
    16: "ZUPT_ACTIVATED", 17: "ZUPT_VALID", 22: "FAST_ALIGNMENT", 23: "EMULATION_MODE",
    **_rvwr(24, "EMLOG"), **_rvwr(28, "MANUAL_GPS"),
})

_PORTS = ("R", "A", "B", "C", "D", "E")

#: INS system status, word 1 (STATUS first word / Std Bin block 16). Bit 24 is the time source:
#: iXblue's decoder and WHOI call it "internal time used", Rock "external time used" — hence the
#: neutral ``TIME_SOURCE``.
SYSTEM_WORD1 = BitTable("SYSTEM1", {
    **_seq(0, (f"INPUT_{p}_ERROR" for p in _PORTS)),
    **_seq(8, (f"INPUT_{p}_ACTIVITY" for p in _PORTS)),
    **_seq(16, (f"OUTPUT_{p}_FULL" for p in _PORTS)), 22: "OUTPUT_ETHERNET_FULL",
    24: "TIME_SOURCE", 26: "ETHERNET_ACTIVITY",
    **_seq(27, (f"PULSE_IN_{p}_ACTIVITY" for p in "ABCD")),
})

#: INS system status, word 2 (STATUS second word / Std Bin block 16). Layout of iXblue's decoder,
#: Rock and WHOI's binary table (phins.md §1.3: not WHOI's older NMEA table, which puts
#: HRP_DEGRADED/HRP_NOT_VALID at bits 16/17).
SYSTEM_WORD2 = BitTable("SYSTEM2", {
    0: "DVL_BOTTOM_TRACK_DETECTED", 1: "DVL_WATER_TRACK_DETECTED", 2: "GPS_DETECTED",
    3: "GPS2_DETECTED", 4: "USBL_DETECTED", 5: "LBL_DETECTED", 6: "DEPTH_DETECTED",
    7: "EMLOG_DETECTED", 8: "DMI_DETECTED", 9: "UTC_DETECTED", 10: "ALTITUDE_DETECTED",
    11: "PPS_DETECTED", 12: "ZUPT_MODE", 14: "MANUAL_GPS_DETECTED", 15: "CTD_DETECTED",
    16: "SIMULATION_MODE", 21: "WAIT_FOR_POSITION", 27: "MPC_OVERLOAD",
    28: "POWER_SUPPLY_FAILURE", 29: "RD_MODE", 30: "CONFIGURATION_SAVED",
})

#: INS user status (``$PHINF``, ``$AIPOV`` last field, Std Bin block 17).
USER = BitTable("USER", {
    **_seq(0, (f"{s}_RECEIVED_VALID" for s in
               ("DVL", "GPS", "DEPTH", "USBL", "LBL", "GPS2", "EMLOG", "MANUAL_GPS", "TIME"))),
    9: "FOG_ANOMALY", 10: "ACC_ANOMALY", 11: "TEMPERATURE_ERROR", 12: "CPU_OVERLOAD",
    13: "DYNAMIC_EXCEEDED", 14: "SPEED_SATURATION", 15: "ALTITUDE_SATURATION",
    **_seq(16, (f"INPUT_{p}_ERROR" for p in "ABCDE")),
    **_seq(21, (f"OUTPUT_{p}_ERROR" for p in "ABCDE")),
    26: "HRP_INVALID", 27: "ALIGNMENT", 28: "FINE_ALIGNMENT", 29: "NAVIGATION", 30: "DEGRADED",
    31: "FAILURE",
})

#: High-level status of ``$PIXSE,HT_STS`` (WHOI ``PixseHtsts.msg`` table; phins.md §1.3).
HIGH_LEVEL = BitTable("HT", {
    0: "SYSTEM_OK", 1: "ALIGNMENT_IN_PROGRESS", 2: "SYSTEM_ERROR", 3: "SYSTEM_WARNING",
    **_seq(4, (f"{unit}_{state}" for unit in ("SERIAL_INPUT", "SERIAL_OUTPUT", "ELECTRONICS", "FOG",
                                              "ACCEL", "CPU", "TEMPERATURE") for state in ("OK", "ERROR"))),
    **_seq(18, (f"NO_{s}_DETECTED" for s in
                ("GPS1", "GPS2", "MANUAL_GPS", "DVL_BOTTOM_TRACK", "DVL_WATER_TRACK", "EMLOG", "DEPTH",
                 "USBL", "LBL", "ALTITUDE", "UTC_SYNC", "PPS_SYNC", "CTD"))),
    31: "ZUPT_MODE_ACTIVATED",
})


def decode_bits(word: int, table: BitTable) -> tuple[str, ...]:
    """Names of the bits set in the 32-bit ``word``, in ascending bit order."""
    word = int(word)
    if not 0 <= word <= 0xFFFFFFFF:
        raise ValueError(f"{table.name} status word {word:#x} does not fit in 32 bits")
    b0, b1, b2, b3 = table.byte_flags()
    return b0[word & 0xFF] + b1[word >> 8 & 0xFF] + b2[word >> 16 & 0xFF] + b3[word >> 24]


def encode_bits(flags: Iterable[str], table: BitTable) -> int:
    """The 32-bit word with exactly the bits named by ``flags`` set (inverse of :func:`decode_bits`)."""
    word = 0
    for flag in flags:
        word |= 1 << table.bit(flag)
    return word


def algo_flags(word1: int, word2: int) -> tuple[str, ...]:
    """Flags of the INS algorithm status words 1 and 2 (``$PIXSE,ALGSTS``, Std Bin block 15)."""
    return decode_bits(word1, ALGO_WORD1) + decode_bits(word2, ALGO_WORD2)


def system_flags(word1: int, word2: int) -> tuple[str, ...]:
    """Flags of the INS system status words 1 and 2 (``$PIXSE,STATUS``, Std Bin block 16)."""
    return decode_bits(word1, SYSTEM_WORD1) + decode_bits(word2, SYSTEM_WORD2)


def user_flags(word: int) -> tuple[str, ...]:
    """Flags of the INS user status word (``$PHINF``, Std Bin block 17)."""
    return decode_bits(word, USER)


def high_level_flags(word: int) -> tuple[str, ...]:
    """Flags of the ``$PIXSE,HT_STS`` high-level status word."""
    return decode_bits(word, HIGH_LEVEL)
