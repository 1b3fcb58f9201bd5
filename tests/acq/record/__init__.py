"""Tests of acq/record/ (and `polecal log` end to end)."""
