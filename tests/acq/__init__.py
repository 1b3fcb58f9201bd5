"""Tests of acq/: protocols, links, clock, device streams, logs and recording."""
