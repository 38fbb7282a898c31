"""Smoke test of bench part (e): a tiny batch measured and rendered (no timing asserted)."""

from __future__ import annotations

from bench import batch_bench


def test_a_small_batch_is_measured_and_rendered():
    model = batch_bench._model()
    row = batch_bench.measure(model, 2, 0.2, fast=False)
    assert row["n"] == 2 and row["failed"] == 0 and row["runs_per_s"] > 0
    assert 0.0 <= row["max_eh"] < 1.0
    text = "\n".join(batch_bench.render({"horizon": 0.2, "dt": 2e-3, "rows": [row]}))
    assert "| 2 | plain, batched |" in text
