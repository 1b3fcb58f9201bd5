"""Tests of acq/device/."""
