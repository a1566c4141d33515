"""``python -m usd_shexp``: the same as the ``usd-shexp`` command."""

import sys

from usd_shexp.cli import main

sys.exit(main())
