"""``uncle-bench``: the command line, a thin face over the Python API."""

from uncle_bench.cli.app import CORE_COMMANDS, add_plugin_commands, app, main

__all__ = ["CORE_COMMANDS", "add_plugin_commands", "app", "main"]
