"""Device streams: one device's bytes → decoded samples with their device times, the same objects
for the live recorder and for reading logs back.

May import: the protocol packages, acq.clock, acq.link, acq top-level modules. Never acq.log,
acq.record, calib, fusion, polecal.
"""
