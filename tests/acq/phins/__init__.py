"""Tests of acq/phins/."""
