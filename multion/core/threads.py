"""Thread pools that share the machine: OpenMP's waiting policy, and numba's thread count for a
block (the renderers', the map agent's kernels)."""

from __future__ import annotations

import os
import sys

#: What OpenMP's idle threads do (``OMP_WAIT_POLICY``) in a multion process unless the user set it.
#: ``PASSIVE``: they sleep when a parallel region ends instead of spinning for the next one.
#: Measured on a 2-core AMD EPYC: ``multion eval`` of ProjNeuralMap beside a ``multion train``
#: kept 4 % of its quiet rate with torch's spinning threads (32 against 774 env-steps/s), 62 % with
#: PASSIVE (478); alone, the two policies are within the run-to-run noise
#: (``benchmarks/shared_machine.py``, docs/benchmarks.md).
OMP_WAIT_POLICY = "PASSIVE"


def passive_openmp() -> bool:
    """Set ``OMP_WAIT_POLICY`` to ``OMP_WAIT_POLICY`` (this module's) for this process and the
    processes it starts, unless the user set it; a no-op once torch is imported (its OpenMP runtime
    has read the variable by then). Returns whether it set it."""
    if "OMP_WAIT_POLICY" in os.environ or "torch" in sys.modules:
        return False
    os.environ["OMP_WAIT_POLICY"] = OMP_WAIT_POLICY
    return True


def apply_threads(n: int) -> None:
    """Size this process's torch and numba thread pools to ``n`` (``n <= 0``: leave their
    defaults): the ``threads`` key of every command that has one, applied by ``multion.cli.main``
    before the command runs (the trainer sets torch's again, and splits the cores between
    distributed ranks when ``threads=0``)."""
    n = int(n)
    if n <= 0:
        return
    # lazy: imported by `import multion` (CLI startup): numba and torch load only when a count is set
    import numba
    import torch

    torch.set_num_threads(n)
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))


class NumbaThreads:
    """Sets numba's thread count for a block and restores it; ``n <= 0`` keeps numba's default.

    numba is imported only when a count is set, so a caller that never sets one pays nothing."""

    def __init__(self, n: int):
        self.n = int(n)
        self.prev = 0

    def __enter__(self) -> "NumbaThreads":
        if self.n > 0:
            # lazy: as in apply_threads
            import numba

            self.prev = numba.get_num_threads()
            numba.set_num_threads(min(self.n, numba.config.NUMBA_NUM_THREADS))
        return self

    def __exit__(self, *exc) -> bool:
        if self.n > 0:
            # lazy: as in apply_threads
            import numba

            numba.set_num_threads(self.prev)
        return False
