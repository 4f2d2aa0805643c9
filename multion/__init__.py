"""multion: Multi-Object Navigation research framework (Marza et al., IROS 2022, re-implemented).

Importing a subpackage registers its plugins; ``multion.core.plugins.load_all()`` imports them all.
"""

__version__ = "0.1.0"

from multion.core.threads import passive_openmp

# before torch loads its OpenMP runtime: idle threads sleep instead of spinning, so that two
# processes on one machine share its cores (multion.core.threads)
passive_openmp()


def _register_gymnasium_envs() -> None:
    """``gymnasium.make("multion/MultiON-v0", config=...)`` after ``import multion``."""
    try:
        # lazy: after passive_openmp() above, which must run before any library loads
        import gymnasium
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        return
    if "multion/MultiON-v0" not in gymnasium.registry:
        gymnasium.register(id="multion/MultiON-v0", entry_point="multion.sim.envs.env:MultiONEnv")


_register_gymnasium_envs()
