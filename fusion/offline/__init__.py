"""Fuse a recorded log window by window with bounded memory, and write the fused outputs as
results come.

May import: fusion.filters, fusion.product, fusion.model, fusion.errors, acq, calib. Never
fusion.live, polecal.
"""
