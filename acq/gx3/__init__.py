"""MicroStrain 3DM-GX3 single-byte protocol: command table, codec, framer, batch decoder, emulator,
session (device set-up), and the port framer that tells single-byte from MIP.

May import: acq top-level modules (errors, message, samples), acq.mip (a GX3-35/-45 speaks MIP),
acq.clock. Never acq.stream, acq.log, acq.record, calib, fusion, polecal.
"""
