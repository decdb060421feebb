"""`python -m caevpr describe|match|info ...`: the same as the `caevpr` command (src/caevpr/cli.py)."""
import sys

from .cli import main

sys.exit(main())
