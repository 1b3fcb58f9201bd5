"""Tests of fusion/model/."""
