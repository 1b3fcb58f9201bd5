"""Tests of fusion/compare/."""
