"""The one exception family of polecal.

Every error a user can cause (a bad file, a bad port, a bad option value) is raised as a
subclass of :class:`PolecalError` whose message names the problem (file, field, value).
The command line turns these into a one-line message and exit status 1; anything else is a
bug and keeps its traceback.
"""


class PolecalError(Exception):
    """Base class of every user-facing polecal error."""


class ProtocolError(PolecalError):
    """Bytes that do not form a valid frame of the protocol they claim to be."""


class DeviceError(PolecalError):
    """A serial port or device that cannot be opened, configured or read."""


class LogFileError(PolecalError):
    """An MCAP log (or raw capture) that cannot be read or written."""
