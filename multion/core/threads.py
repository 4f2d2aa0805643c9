"""Thread counts of numba's parallel kernels (the renderers', the map agent's)."""

from __future__ import annotations


class NumbaThreads:
    """Sets numba's thread count for a block and restores it; ``n <= 0`` keeps numba's default.

    numba is imported only when a count is set, so a caller that never sets one pays nothing."""

    def __init__(self, n: int):
        self.n = int(n)
        self.prev = 0

    def __enter__(self) -> "NumbaThreads":
        if self.n > 0:
            import numba

            self.prev = numba.get_num_threads()
            numba.set_num_threads(min(self.n, numba.config.NUMBA_NUM_THREADS))
        return self

    def __exit__(self, *exc) -> bool:
        if self.n > 0:
            import numba

            numba.set_num_threads(self.prev)
        return False
