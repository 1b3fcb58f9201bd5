"""Tests of polecal/: the commands, config, README, packaging."""
