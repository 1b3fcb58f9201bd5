"""Tests of acq/gx3/."""
