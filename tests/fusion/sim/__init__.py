"""Tests of fusion/sim/."""
