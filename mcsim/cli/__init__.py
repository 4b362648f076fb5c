"""The command line: ``mcsim <command>`` (:mod:`.commands`) and ``mcsim bench`` (:mod:`.bench`)."""

from .commands import cli, main, run

__all__ = ["cli", "main", "run"]
