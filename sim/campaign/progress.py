"""What the person running a campaign sees on stderr: notes, a progress bar, a steady ETA."""

from __future__ import annotations

import sys
import time


def note(message: str) -> None:
    """One line for the person running the campaign (stderr)."""
    print(f"lander: {message}", file=sys.stderr, flush=True)


def eta_s(elapsed_s: float, completed: int, remaining: int, parallel: int) -> float | None:
    """Seconds left to fly ``remaining`` runs, from the mean run time so far.

    ``completed`` runs ended in ``elapsed_s`` on ``parallel`` workers. While no more
    runs than workers have ended, they flew side by side, each taking about
    ``elapsed_s``; later each worker has flown ``completed / parallel`` runs in
    ``elapsed_s``. The remaining runs share the workers the same way.

    Returns:
        None until a run has ended (no estimate yet); 0.0 when nothing remains.
    """
    if remaining <= 0:
        return 0.0
    if completed < 1:
        return None
    parallel = max(1, parallel)
    mean_run_s = elapsed_s * min(completed, parallel) / completed
    return remaining * mean_run_s / min(parallel, remaining)


class Eta:
    """A steady time to go: re-estimated as each run ends, counting down in between.

    Args:
        remaining: runs this session has to fly.
        parallel: runs flown at the same time (the number of workers).
        start_s: when the session started (a `time.monotonic` reading).
    """

    def __init__(self, remaining: int, parallel: int, start_s: float):
        self.remaining = remaining
        self.parallel = parallel
        self.start_s = start_s
        self.completed = 0
        self.finish_s: float | None = start_s if remaining <= 0 else None

    def run_ended(self, now_s: float) -> None:
        """Count one ended run and re-estimate the finish time."""
        self.completed += 1
        self.remaining = max(0, self.remaining - 1)
        left_s = eta_s(now_s - self.start_s, self.completed, self.remaining, self.parallel)
        self.finish_s = None if left_s is None else now_s + left_s

    def left_s(self, now_s: float) -> float | None:
        """Seconds to go at ``now_s`` (None before the first run ended)."""
        return None if self.finish_s is None else max(0.0, self.finish_s - now_s)


def format_eta(left_s: float | None) -> str:
    """``ETA h:mm:ss``, or ``ETA --`` while there is no estimate."""
    if left_s is None:
        return "ETA --"
    total_s = int(round(left_s))
    return f"ETA {total_s // 3600}:{total_s // 60 % 60:02d}:{total_s % 60:02d}"


class Progress:
    """A rich progress bar with a steady ETA and running success rates.

    Silent when off or when stderr is not a terminal.

    Args:
        counts: selector -> [successes, runs] of the records already there.
    """

    def __init__(self, enabled: bool, total: int, counts: dict, selectors, parallel: int):
        self.selectors = selectors
        self.counts = {s: [0, 0] for s in selectors}  # selector -> [successes, runs]
        for s, (k, n) in counts.items():
            c = self.counts.setdefault(s, [0, 0])
            c[0] += k
            c[1] += n
        done = sum(n for _, n in counts.values())
        self.eta = Eta(total - done, parallel, time.monotonic())
        self.bar = None
        if enabled and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                ProgressColumn,
                TextColumn,
                TimeElapsedColumn,
            )
            from rich.text import Text

            eta = self.eta

            class EtaColumn(ProgressColumn):
                def render(self, task):
                    return Text(
                        format_eta(eta.left_s(time.monotonic())), style="progress.remaining"
                    )

            self.bar = Progress(
                TextColumn("runs"),
                BarColumn(bar_width=20),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                EtaColumn(),
                TextColumn("{task.fields[rates]}"),
                console=Console(file=sys.stderr),
            )
            self.task = self.bar.add_task("runs", total=total, completed=done, rates=self._rates())
            self.bar.start()

    def _count(self, record):
        c = self.counts.setdefault(record.get("selector"), [0, 0])
        c[0] += bool(record.get("success"))
        c[1] += 1

    def _rates(self) -> str:
        rates = [f"{s} {100 * k / n:.0f}%" if n else f"{s} -" for s, (k, n) in self.counts.items()]
        return "success " + " ".join(rates)

    def add(self, record):
        """Count a run that ended: its success, the ETA, the bar."""
        self._count(record)
        self.eta.run_ended(time.monotonic())
        if self.bar is not None:
            self.bar.update(self.task, advance=1, rates=self._rates())

    def close(self):
        """Take the bar off the terminal."""
        if self.bar is not None:
            self.bar.stop()
