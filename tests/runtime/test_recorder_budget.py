"""The recorder's per-key budget: token buckets, one per key, independent of each other."""

from __future__ import annotations

import pytest

from phalanx.errors import InputError
from phalanx.runtime.recorder import KeyBudget


def test_a_key_gets_its_burst_then_its_rate():
    b = KeyBudget(rate_hz=100.0)
    assert sum(b.admit("op/2", 0.0) for _ in range(1000)) == 100  # one second of burst
    assert sum(b.admit("op/2", 0.5) for _ in range(1000)) == 50  # then 100/s
    assert sum(b.admit("op/2", 10.0) for _ in range(1000)) == 100  # the burst never exceeds one second


def test_a_flood_on_one_key_spends_only_that_keys_budget():
    b = KeyBudget(rate_hz=20.0)
    admitted = {"op/2": 0, "truth": 0}
    for k in range(100_000):  # 10 s: op/2 at 10 kHz, truth at 20 Hz
        t = k * 1e-4
        admitted["op/2"] += b.admit("op/2", t)
        if k % 500 == 0:
            admitted["truth"] += b.admit("truth", t)
    assert admitted["truth"] == 200
    assert admitted["op/2"] == pytest.approx(20 + 20 * 10, abs=2)


def test_budget_must_be_positive():
    with pytest.raises(InputError, match="must be > 0"):
        KeyBudget(rate_hz=0.0)
