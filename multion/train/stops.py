"""Stopping a run cleanly: SIGTERM (SLURM, docker, ``timeout``) or Ctrl-C asks the training loop to
stop after the current update and write a checkpoint (``StopSignals``); ``TrainingStopped`` then
ends the process with 128 + the signal number and the ``resume=`` line.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional

from tqdm.auto import tqdm


class TrainingStopped(SystemExit):
    """Training stopped by a signal after writing a checkpoint; ``exit_code`` is 128 + the signal."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.exit_code = 128 + int(signum)


#: Signals that stop training like SIGTERM, besides SIGTERM and SIGINT (a submitit job of a sweep adds
#: SIGUSR2, its time-limit / preemption signal: multion.experiments.sweep_state).
EXTRA_STOP_SIGNALS: List[int] = []
#: Called with the number of every stop signal a run receives, before it is handled (a sweep notes it).
STOP_LISTENERS: List[Any] = []


class StopSignals:
    """While installed (one-process runs, main thread): the first SIGTERM or SIGINT asks the loop
    to stop after the current update, with a checkpoint; a second one stops at once
    (``KeyboardInterrupt``: the last periodic checkpoint stays).  ``immediate``: every signal
    stops at once (after the loop, when nothing is left to checkpoint)."""

    def __init__(self, enabled: bool = True):
        import threading

        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.signum: Optional[int] = None
        self.immediate = False
        self._old: Dict[int, Any] = {}

    def install(self) -> "StopSignals":
        import signal

        if self.enabled and not self._old:
            for s in (signal.SIGTERM, signal.SIGINT, *EXTRA_STOP_SIGNALS):
                self._old[s] = signal.signal(s, self._handle)
        return self

    def restore(self) -> None:
        import signal

        for s, old in self._old.items():
            signal.signal(s, old)
        self._old = {}

    @property
    def name(self) -> str:
        import signal

        return signal.Signals(self.signum).name if self.signum else ""

    def _handle(self, signum, frame) -> None:  # noqa: ARG002
        import signal
        import sys

        for listener in STOP_LISTENERS:
            listener(signum)
        first = self.signum is None
        self.signum = self.signum or signum
        if self.immediate or not first:
            raise KeyboardInterrupt(f"stopped by {signal.Signals(signum).name}")
        tqdm.write(f"multion: {signal.Signals(signum).name}: training stops after this update and writes a "
                   "checkpoint (send it again to stop at once)", file=sys.stderr)
