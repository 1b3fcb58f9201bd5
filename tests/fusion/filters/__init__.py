"""Tests of fusion/filters/."""
