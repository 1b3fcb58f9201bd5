"""From command-line choices and the config to the list of devices a logger records.

Keeps the rules in one place for ``polecal log``, ``polecal deck`` and the demo: topic names
(``gx3``, ``phins``, ``phins2``, …, ``adv``), speeds (explicit, from the config, or detected), and
per-device options (protocol, configure or attach, output rate; the ADV's sampling rate and
coordinate system until its configuration is seen — it is listen-only).
"""

from __future__ import annotations

from acq.device.streams import make_stream
from acq.errors import DeviceError
from acq.link.serial_link import autodetect_baud
from acq.record.logger import DeviceSpec

__all__ = ["ADV_BAUD", "detect_baud", "device_specs"]

ADV_BAUD = 115200
"""Default Nortek Vector speed (bit/s) when none is given (polecal's Vector emulator's too)."""


def detect_baud(kind: str, url: str, **options) -> int:
    """The speed at which the device on ``url`` sends frames that pass their checksums."""

    def looks_valid(data: bytes) -> bool:
        stream = make_stream(kind, kind, **options)
        stream.feed(data)
        return stream.stats.frame_count >= 2

    from acq.gx3 import codec as gx3_codec  # local: only needed when detecting a GX3

    probe = gx3_codec.firmware() if kind == "gx3" and options.get("protocol") != "mip" else b""
    return autodetect_baud(url, looks_valid, probe=probe)


def device_specs(*, gx3: str | None, phins: list[str], gx3_baud, phins_baud, gx3_protocol: str,
                 phins_protocol: str, configure: bool, gx3_rate_hz: float, adv: str | None = None,
                 adv_baud=ADV_BAUD, adv_rate_hz: float | None = None,
                 adv_coord: str | None = None) -> list[DeviceSpec]:
    """Devices to record; a baud of ``"auto"`` is detected now.

    adv : the Nortek Vector port, or None. adv_rate_hz, adv_coord : its sampling rate (Hz) and
    coordinate system (xyz, beam, enu) until a user configuration record says (default
    :data:`acq.device.adv_stream.DEFAULT_FS_HZ`, unknown).
    """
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
    if adv:
        options = {}
        if adv_rate_hz is not None:
            options["fs_hz"] = float(adv_rate_hz)
        if adv_coord is not None:
            options["coord_system"] = adv_coord
        baud = detect_baud("adv", adv, **options) if adv_baud == "auto" else (adv_baud or ADV_BAUD)
        specs.append(DeviceSpec("adv", "adv", adv, baud, False, options))
    if not specs:
        raise DeviceError("no device given: name at least one of --gx3 PORT, --phins PORT, --adv PORT")
    return specs
