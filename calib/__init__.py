"""polecal calibration layer: frames and rotations, geometry config, alignment.

Depends on :mod:`acq` only (DESIGN.md §2).
"""
