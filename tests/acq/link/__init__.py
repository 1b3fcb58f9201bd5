"""Tests of acq/link/."""
