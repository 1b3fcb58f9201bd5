"""The polecal application: the ``polecal`` command and the deck terminal UI.

It imports the three layers (:mod:`acq`, :mod:`calib`, :mod:`fusion`) and adds no
algorithms of its own.
"""

__version__ = "0.1.0"
