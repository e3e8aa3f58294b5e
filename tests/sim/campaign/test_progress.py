"""The campaign's ETA: from the mean run time and the workers, steady between runs."""

import pytest

from sim.campaign.progress import Eta, eta_s, format_eta


def test_eta_from_the_mean_run_time_and_the_workers():
    assert eta_s(5.0, 0, 10, 2) is None  # no run ended yet: no estimate
    assert eta_s(5.0, 3, 0, 2) == 0.0
    # One worker, 10 s per run: 4 runs left take 40 s.
    assert eta_s(20.0, 2, 4, 1) == pytest.approx(40.0)
    # Two workers: the first two runs flew side by side, 10 s each; 4 left on 2 workers.
    assert eta_s(10.0, 1, 5, 2) == pytest.approx(25.0)
    assert eta_s(10.0, 2, 4, 2) == pytest.approx(20.0)
    assert eta_s(20.0, 4, 2, 2) == pytest.approx(10.0)
    # The last run alone keeps one worker busy for a whole run.
    assert eta_s(20.0, 4, 1, 2) == pytest.approx(10.0)


def test_eta_is_steady_between_runs_and_counts_down():
    eta = Eta(remaining=6, parallel=2, start_s=100.0)
    assert eta.left_s(105.0) is None and format_eta(None) == "ETA --"
    eta.run_ended(110.0)
    eta.run_ended(110.0)
    assert eta.left_s(110.0) == pytest.approx(20.0)
    seen = [eta.left_s(110.0 + 0.5 * k) for k in range(30)]
    assert all(v is not None for v in seen)
    assert all(a >= b for a, b in zip(seen, seen[1:], strict=False))  # only down
    assert seen[-1] == pytest.approx(5.5)
    assert eta.left_s(1000.0) == 0.0
    assert format_eta(3725.4) == "ETA 1:02:05"
