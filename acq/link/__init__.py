"""Serial links: open/read/reconnect a port, emulated devices behind pseudo-terminals, byte-level
fault injection, udev rules for stable device names.

May import: acq top-level modules (errors, atomic_file). Never a protocol package, acq.device,
acq.log, acq.record, calib, fusion, polecal.
"""
