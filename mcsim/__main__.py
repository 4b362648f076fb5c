"""``python -m mcsim`` runs the command line."""

from .cli.commands import run

run()
