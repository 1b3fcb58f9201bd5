"""From command-line choices and the config to the list of devices a logger records.

Keeps the rules in one place for ``polecal log``, ``polecal deck`` and the demo: topic names
(``gx3``, ``phins``, ``phins2``, …), speeds (explicit, from the config, or detected), and
per-device options (protocol, configure or attach, output rate).
"""

from __future__ import annotations

from acq.errors import DeviceError
from acq.logger import DeviceSpec
from acq.serial_link import autodetect_baud
from acq.streams import make_stream

__all__ = ["detect_baud", "device_specs"]


def detect_baud(kind: str, url: str, **options) -> int:
    """The speed at which the device on ``url`` sends frames that pass their checksums."""

    def looks_valid(data: bytes) -> bool:
        stream = make_stream(kind, kind, **options)
        stream.feed(data)
        return stream.stats.frame_count >= 2

    from acq import gx3_codec  # local: only needed when detecting a GX3

    probe = gx3_codec.firmware() if kind == "gx3" and options.get("protocol") != "mip" else b""
    return autodetect_baud(url, looks_valid, probe=probe)


def device_specs(*, gx3: str | None, phins: list[str], gx3_baud, phins_baud, gx3_protocol: str,
                 phins_protocol: str, configure: bool, gx3_rate_hz: float) -> list[DeviceSpec]:
    """Devices to record; a baud of ``"auto"`` is detected now."""
    specs = []
    if gx3:
        options = {"protocol": gx3_protocol, "rate_hz": gx3_rate_hz}
        baud = detect_baud("gx3", gx3, protocol=gx3_protocol) if gx3_baud == "auto" else gx3_baud
        specs.append(DeviceSpec("gx3", "gx3", gx3, baud, configure, options))
    for i, url in enumerate(phins):
        name = "phins" if i == 0 else f"phins{i + 1}"
        options = {"protocol": phins_protocol}
        baud = detect_baud("phins", url, **options) if phins_baud == "auto" else phins_baud
        specs.append(DeviceSpec("phins", name, url, baud, True, options))
    if not specs:
        raise DeviceError("no device given: name at least one of --gx3 PORT, --phins PORT")
    return specs
