"""The current product: ocean current from the ADV and the fused head motion, its quality flags,
its exports (CF NetCDF, CSV).

May import: fusion.filters, fusion.model, fusion.errors, fusion.rowwise, acq, calib. Never
fusion.offline, fusion.live, polecal.
"""
