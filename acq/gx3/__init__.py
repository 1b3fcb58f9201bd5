"""MicroStrain 3DM-GX3 single-byte protocol: command table, codec, framer, batch decoder, emulator,
and the port framer that tells single-byte from MIP.

May import: acq top-level modules (errors, message, samples), acq.mip (a GX3-35/-45 speaks MIP).
Never acq.link, acq.device, acq.log, acq.record, calib, fusion, polecal.
"""
