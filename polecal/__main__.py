"""``python -m polecal`` runs the ``polecal`` command."""

from polecal.cli import entry_point

entry_point()
