"""The simple methods the filters are judged against (baselines) and velocity errors by
frequency band.

May import: fusion.model, fusion.errors, fusion.rowwise, acq, calib. Never fusion.filters,
fusion.product, fusion.offline, fusion.live, polecal.
"""
