"""MCAP logs (DESIGN.md §7): writer, reader, recovery, JSON schemas and Foxglove messages, windows and
arrays read back, replay of raw channels, raw captures.

May import: acq.device, the protocol packages, acq.clock, acq top-level modules.
Never acq.link, acq.record, calib, fusion, polecal.
"""
