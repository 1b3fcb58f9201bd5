"""What every estimator works on: inputs (geometry, per-sample arrays), PHINS-derived rates, noise
parameters (and their Allan-deviation estimate), discretisation, motion deltas.

May import: fusion.errors, fusion.rowwise, acq, calib. Never the other fusion packages, polecal.
"""
