"""Calibration-layer errors (subclasses of :class:`acq.errors.PolecalError`)."""

from acq.errors import PolecalError


class ConfigError(PolecalError):
    """A geometry/sensor configuration file with a missing, unknown or invalid key."""


class CalibrationError(PolecalError):
    """Data that cannot support the requested calibration (e.g. an unobservable axis)."""
