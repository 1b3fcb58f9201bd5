"""Subcommands of ``polecal``: thin argument parsing around library functions."""
