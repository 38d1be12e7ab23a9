"""``python -m verne_mb``: the same as the ``verne-mb`` command."""

from verne_mb.cli import entry_point

entry_point()
