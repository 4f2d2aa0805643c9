"""multion.cli: the ``multion`` command (``main``), its commands, the override checks and the
commands' config schemas.

The top floor: may import every other part of multion; nothing imports it.
"""

from multion.cli.main import main

__all__ = ["main"]
