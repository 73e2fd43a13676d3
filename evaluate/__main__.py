"""``python -m evaluate``: see evaluate/cli.py."""

import sys

from .cli import main

sys.exit(main())
