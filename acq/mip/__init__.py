"""MicroStrain MIP protocol (GX3-35/-45): descriptor table, codec, framer, batch decoder, emulator.

May import: acq top-level modules (errors, message, samples), acq.clock. Never another protocol
package, acq.device, acq.log, acq.record, calib, fusion, polecal.
"""
