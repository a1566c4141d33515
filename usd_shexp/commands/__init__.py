"""The ``usd-shexp`` sub-commands, one module each (``register(subparsers)``).

Shared by every command: :class:`UsageError` (bad input a user can fix,
reported on stderr with exit code 2).  It lives here, not in
:mod:`usd_shexp.cli`, so that the commands never import the dispatcher that
imports them.
"""


class UsageError(Exception):
    """Bad input a user can fix: reported on stderr, exit code 2."""
