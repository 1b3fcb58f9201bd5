"""Tests of acq/clock/."""
