"""Tests of calib/."""
