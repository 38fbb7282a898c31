"""Robustness campaigns: many runs of one diagram with varied parameters, in chunks.

A campaign file (TOML, ``docs/campaign-format.md``) names a diagram file, the parameters to
vary (grids, uniform/normal/choice draws with a seed, sign corners, one-at-a-time studies),
the metrics computed per run, pass/fail criteria and what the report ranks.
``blocksim sweep CAMPAIGN.toml`` runs it on a local process pool or a Dask cluster, writes
each finished chunk atomically, resumes after any interruption and reports.

* :mod:`~blocksim.campaign.spec` — reading campaign files and planning them, with
  :mod:`~blocksim.campaign.schema` (tables and keys), :mod:`~blocksim.campaign.cases`
  (resolving names, generating cases) and :mod:`~blocksim.campaign.measures` (metrics, traces,
  criteria, report);
* :mod:`~blocksim.campaign.metrics` — the metric-function registry and the generic metrics;
* :mod:`~blocksim.campaign.execute` — :func:`run_chunk`, the one place cases are simulated;
* :mod:`~blocksim.campaign.store` — the output folder: manifest, chunk files, resume;
* :mod:`~blocksim.campaign.sweep` — executors, progress, the ``sweep`` command;
* :mod:`~blocksim.campaign.report` — summary, table, plots, sensitivity ranking.

This package has no application knowledge; applications register metric functions with
:func:`register_metric` (ahv_blocks registers ``ahv.scenario``).
"""

from __future__ import annotations

import importlib
from typing import Any

#: The names this package exports, by the submodule that defines them. They are imported on
#: first use: an application registering its metric functions at start-up (every ``blocksim``
#: command loads the ``blocksim.blocks`` entry points) imports :mod:`~blocksim.campaign.metrics`
#: only, not the campaign machinery.
_EXPORTS = {
    "execute": ("Case", "CaseResult", "ChunkSpec", "Criterion", "MetricSpec", "TraceSpec",
                "run_chunk"),
    "metrics": ("RunData", "get_metric", "metric_functions", "register_metric"),
    "spec": ("Campaign", "Plan", "load_campaign"),
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
