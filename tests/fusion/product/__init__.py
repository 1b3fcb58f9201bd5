"""Tests of fusion/product/."""
