"""Stopping a campaign: SIGINT and SIGTERM as `CampaignInterrupted`, never mid-way.

SIGINT and SIGTERM stop a campaign cleanly: queued runs are cancelled, the worker
processes killed, attempt folders removed, and `CampaignInterrupted` raised (``lander
mc`` prints how to resume and exits 130 or 143). Worker processes also die with the
campaign process when it is killed (`sim.campaign.executors.die_with_parent`).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

# The signals that stop a campaign cleanly (the exit status is 128 + the signal).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class CampaignInterrupted(KeyboardInterrupt):
    """A campaign stopped by SIGINT or SIGTERM, cleanly (nothing partial left).

    Attributes:
        signum: the signal.
        exit_status: 128 + signum (130 for SIGINT, 143 for SIGTERM).
        recorded: records present when it stopped (set by `run_campaign`).
        planned: records the campaign plans.
    """

    def __init__(self, signum: int):
        self.signum = int(signum)
        self.exit_status = 128 + self.signum
        self.recorded: int | None = None
        self.planned: int | None = None
        super().__init__(f"stopped by {signal.Signals(self.signum).name}")


class StopSignals:
    """SIGINT and SIGTERM as `CampaignInterrupted`, held back inside `critical` sections.

    The first signal raises (at once, or when the critical section it came in ends);
    later ones are ignored while the campaign cleans up.
    """

    def __init__(self):
        self.pending: int | None = None
        self.depth = 0

    def handle(self, signum, frame) -> None:
        """The signal handler: raise now, or when the critical section ends."""
        for s in STOP_SIGNALS:
            signal.signal(s, signal.SIG_IGN)
        if self.depth:
            self.pending = signum
            return
        raise CampaignInterrupted(signum)

    @contextmanager
    def critical(self) -> Iterator[None]:
        """A block that a stop signal never cuts in two (starting a worker, keeping a run)."""
        self.depth += 1
        try:
            yield
        finally:
            self.depth -= 1
        if not self.depth and self.pending is not None:
            raise CampaignInterrupted(self.pending)


@contextmanager
def stop_on_signals() -> Iterator[StopSignals]:
    """Install `StopSignals` for SIGINT and SIGTERM (main thread only)."""
    stop = StopSignals()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {s: signal.signal(s, stop.handle) for s in STOP_SIGNALS}
    try:
        yield stop
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
