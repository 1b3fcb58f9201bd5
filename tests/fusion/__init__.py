"""Tests of fusion/."""
