"""Tests of acq/log/."""
