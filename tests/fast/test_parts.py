"""Large diagrams: the right-hand side and outputs (evaluate) split into part functions, same
numbers."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("numba")

import blocksim as bs  # noqa: E402
from blocksim.backends.numba import codegen  # noqa: E402
from blocksim.files import DiagramFile  # noqa: E402

from .test_agreement import assert_same  # noqa: E402

TDNDO = Path(__file__).resolve().parents[2] / "diagrams" / "bench" / "td_ndo_loop.toml"


def test_a_plan_in_parts_gives_the_same_run(monkeypatch):
    # Parts of a few calls each: a small diagram takes the large diagrams' layout.
    monkeypatch.setattr(codegen, "CHUNK_LINES", 12)
    model = DiagramFile.read(TDNDO).build()
    plan = model.fast_plan()
    assert "def evaluate_3(" in plan.source
    for kw in ({"solver": "rk4", "dt": 1e-3}, {"solver": "RK45", "rtol": 1e-6, "atol": 1e-8}):
        fast = bs.simulate(model, 5.0, log_dt=0.05, fast=True, **kw)
        assert_same(fast, bs.simulate(model, 5.0, log_dt=0.05, fast=False, **kw))


def test_small_diagrams_keep_one_function():
    plan = DiagramFile.read(TDNDO).build().fast_plan()
    assert "def evaluate_0(" not in plan.source
