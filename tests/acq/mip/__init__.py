"""Tests of acq/mip/."""
