"""One device on a port: what is on it (the port probe), bringing a GX3 up (its session), and its
stream: bytes → decoded samples with their device times, the same objects for the live
recorder and for reading logs back.

May import: the protocol packages, acq.clock, acq top-level modules. Never acq.link, acq.log,
acq.record, calib, fusion, polecal.
"""
