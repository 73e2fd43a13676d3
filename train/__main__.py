"""``python -m train``: see train/run.py."""

import sys

from .run import main

sys.exit(main())
