"""multion: Multi-Object Navigation research framework (Marza et al., IROS 2022, re-implemented).

Importing a subpackage registers its plugins; ``multion.plugins.load_all()`` imports them all.
"""

__version__ = "0.1.0"
