"""Time: the host clock, per-device clock discipline (DESIGN.md §4), unwrapping device tick counters.

May import: acq top-level modules (errors). Nothing else of polecal.
"""
