"""Fixtures shared by several test modules."""

from __future__ import annotations

import pytest


@pytest.fixture
def no_work(monkeypatch):
    """Make any episode, sweep cell or render fail the test: bad input must be refused before work starts."""
    from agents import evaluate as ev
    from agents import render, sweep

    calls = []

    def forbidden(*a, **k):
        calls.append((a, k))
        raise AssertionError("work started despite bad input")

    for mod, name in ((ev, "evaluate"), (ev, "run_episode"), (sweep, "run_sweep"), (render, "render_episode")):
        monkeypatch.setattr(mod, name, forbidden)
    return calls
