"""polecal fusion layer: truth simulator, motion deltas, Kalman filters, currents.

Depends on :mod:`acq` and :mod:`calib` (DESIGN.md §2).
"""
