"""Tests of polecal/deck/."""
