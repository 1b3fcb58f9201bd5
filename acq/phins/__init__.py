"""iXblue PHINS: NMEA (table, codec, framer, epoch assembly) and Std Bin (table, codec, framer, batch
decoder), the port framer that tells them apart, the status words, and both emulators.

May import: acq top-level modules (errors, message, samples), acq.clock. Never another
protocol package, acq.device, acq.log, acq.record, calib, fusion, polecal.
"""
