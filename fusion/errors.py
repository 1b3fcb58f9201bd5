"""Fusion-layer errors (subclass of :class:`acq.errors.PolecalError`)."""

from acq.errors import PolecalError


class FusionError(PolecalError):
    """Inputs, geometry or noise parameters the fusion cannot work with (message names which and why)."""
