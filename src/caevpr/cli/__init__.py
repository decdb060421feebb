"""The `caevpr` command: one subcommand per user-facing job (describe, match, info, export, config,
publish, longrun), each a thin layer over the module that does it."""

from .commands import main  # noqa: E402  (the `caevpr` entry point: pyproject's caevpr.cli:main)

__all__ = ["main"]
