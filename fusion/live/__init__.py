"""The live fusion pipeline: samples as they arrive → the live filter.

May import: fusion.filters, fusion.model, fusion.errors, acq, calib. Never fusion.offline,
polecal.
"""
