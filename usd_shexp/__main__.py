"""``python -m usd_shexp``: the same as the ``usd-shexp`` command."""

import sys

from .cli import main

sys.exit(main())
