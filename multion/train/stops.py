"""Stopping a run cleanly: SIGTERM (SLURM, docker, ``timeout``) or Ctrl-C asks the training loop to
stop after the current update and write a checkpoint (``StopSignals``); ``TrainingStopped`` then
ends the process with 128 + the signal number and the ``resume=`` line.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from typing import Any, Callable, Dict, List, Optional

from tqdm.auto import tqdm


class TrainingStopped(SystemExit):
    """Training (or a sweep) stopped by a signal after writing a checkpoint; ``exit_code`` is 128 +
    the signal.  ``signum``, and for a training run the ``update`` and ``env_steps`` it stopped after
    and its ``checkpoint``, are fields (a sweep records them; nothing parses the message)."""

    def __init__(
        self,
        message: str,
        signum: int,
        update: Optional[int] = None,
        env_steps: Optional[int] = None,
        checkpoint: Optional[str] = None,
    ):
        super().__init__(message)
        self.signum = int(signum)
        self.exit_code = 128 + self.signum
        self.update = update
        self.env_steps = env_steps
        self.checkpoint = checkpoint


class StopHooks:
    """What a caller around the training loop (a sweep) adds to how a run stops, held in one object
    (``HOOKS``, this process's: signal handlers are per process):

    - ``extra_signals``: signals that stop training like SIGTERM, besides SIGTERM and SIGINT (a
      submitit job of a sweep adds SIGUSR2, its time-limit / preemption signal);
    - ``listeners``: called with the number of every stop signal a run receives, before it is
      handled (a sweep notes it);
    - ``pending``: called when a run's stop signals are installed; each returns a signal number if a
      stop was asked for before (a sweep stopping while this job set up), which the run then treats
      as received, else None.
    """

    def __init__(self) -> None:
        self.extra_signals: List[int] = []
        self.listeners: List[Callable[[int], None]] = []
        self.pending: List[Callable[[], Optional[int]]] = []

    def listen(self, listener: Callable[[int], None]) -> None:
        """Add ``listener`` once."""
        if listener not in self.listeners:
            self.listeners.append(listener)


#: This process's stop hooks (the sweep machinery fills them; a plain run leaves them empty).
HOOKS = StopHooks()
#: A second stop signal within this many seconds of the first is the same stop (a terminal's Ctrl-C
#: reaches every process of its group, and a sweep passes it on to its jobs), not a "stop at once".
REPEAT_WINDOW_S = 2.0


class StopSignals:
    """While installed (one-process runs, main thread): the first SIGTERM or SIGINT asks the loop
    to stop after the current update, with a checkpoint; a second one stops at once
    (``KeyboardInterrupt``: the last periodic checkpoint stays).  ``immediate``: every signal
    stops at once (after the loop, when nothing is left to checkpoint)."""

    def __init__(self, enabled: bool = True, hooks: Optional[StopHooks] = None):
        self.hooks = hooks if hooks is not None else HOOKS
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.signum: Optional[int] = None
        self._first_at = 0.0
        self.immediate = False
        self._old: Dict[int, Any] = {}

    def install(self) -> "StopSignals":
        if self.enabled and not self._old:
            for s in (signal.SIGTERM, signal.SIGINT, *self.hooks.extra_signals):
                self._old[s] = signal.signal(s, self._handle)
            for check in self.hooks.pending:
                pending = check()
                if pending is not None and self.signum is None:
                    self.signum, self._first_at = int(pending), time.monotonic()
                    tqdm.write(
                        f"multion: {signal.Signals(self.signum).name} came before training: it stops "
                        "after its first update and writes a checkpoint",
                        file=sys.stderr,
                    )
        return self

    def restore(self) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)
        self._old = {}

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum else ""

    def _handle(self, signum, frame) -> None:  # noqa: ARG002

        for listener in self.hooks.listeners:
            listener(signum)
        first = self.signum is None
        if not first and not self.immediate and time.monotonic() - self._first_at < REPEAT_WINDOW_S:
            return  # the same stop, arriving twice
        if first:
            self._first_at = time.monotonic()
        self.signum = self.signum or signum
        if self.immediate or not first:
            raise KeyboardInterrupt(f"stopped by {signal.Signals(signum).name}")
        tqdm.write(
            f"multion: {signal.Signals(signum).name}: training stops after this update and writes a "
            "checkpoint (send it again to stop at once)",
            file=sys.stderr,
        )
