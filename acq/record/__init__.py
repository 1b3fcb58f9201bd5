"""Recording: each device's recorder, the dive logger, device set-up from the config, the live
Foxglove view.

May import: everything in acq. Never calib, fusion, polecal.
"""
