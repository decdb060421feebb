"""`python -m caevpr <subcommand> ...`: the same as the `caevpr` command (src/caevpr/cli/commands.py)."""
import sys

from .cli import main

sys.exit(main())
