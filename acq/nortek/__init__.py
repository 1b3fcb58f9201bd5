"""Nortek Vector ADV: table, codec, framer, batch decoder, emulator, and the ADV record decoder.

May import: acq top-level modules (errors, message, samples), acq.clock, acq.gx3 (shared codec
helpers). Never acq.device, acq.log, acq.record, calib, fusion, polecal.
"""
