"""polecal acquisition layer: device protocols, framers, serial links, clocks and logs.

Nothing in this package knows about calibration or fusion (DESIGN.md §2).
"""
