"""The `objtrack` command line: one module per command, registered on the app in cli/app.py.

Command modules import only Typer and the option declarations at import time; each command
imports what it needs when it runs, so that `objtrack --help` and `objtrack info` stay quick.
"""

from objtrack_cli.cli import compare, detect, evaluate, info, run, simulate  # noqa: F401
from objtrack_cli.cli.app import app, main

# --help lists the commands in the order one meets them.
ORDER = ("info", "detect", "run", "compare", "eval", "simulate")
app.registered_commands.sort(key=lambda c: ORDER.index(c.name))

__all__ = ["app", "main"]
