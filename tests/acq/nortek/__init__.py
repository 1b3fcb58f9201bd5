"""Tests of acq/nortek/."""
