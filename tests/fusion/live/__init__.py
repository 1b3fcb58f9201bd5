"""Tests of fusion/live/."""
