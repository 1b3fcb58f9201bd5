"""Simulator errors (subclass of :class:`acq.errors.PolecalError`)."""

from acq.errors import PolecalError


class SimulationError(PolecalError):
    """A simulation that cannot run as asked: a bad parameter value, or an output that cannot be written."""
