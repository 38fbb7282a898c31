"""What each campaign run measures: metrics, traces, criteria and the report's choices.

Resolved against the built model once per campaign (:meth:`Campaign.plan
<blocksim.campaign.spec.Campaign.plan>`): metric functions must be registered and their
signals exist, traces name signals, criteria name metrics, and ``[report]`` names metrics.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from blocksim.campaign.execute import REDUCTIONS, Criterion, MetricSpec, TraceSpec
from blocksim.campaign.metrics import get_metric
from blocksim.campaign.schema import is_finite_number, is_number
from blocksim.errors import DiagramError, suggest
from blocksim.files.document import FileContext
from blocksim.run.settings import MAX_SAMPLES


@dataclass(frozen=True)
class ReportSettings:
    """The ``[report]`` table: which metrics rank the worst cases and get a sensitivity."""

    worst: tuple[str, ...]
    n_worst: int
    sensitivity: tuple[str, ...]



def resolve_metrics(ctx: FileContext, table: Mapping[str, dict[str, Any]], model: Any
                    ) -> list[MetricSpec]:
    """The ``[metrics]`` table: registered metric functions, their options and signals."""
    out = []
    for name, t in table.items():
        path = ("metrics",)
        try:
            fn = get_metric(t["fn"])
        except DiagramError as e:
            raise ctx.error(f"metric {name!r}: {e}", path, name) from None
        options = {k: v for k, v in t.items() if k != "fn"}
        problem = fn.check_options(options)
        if problem:
            raise ctx.error(f"metric {name!r}: {problem}", path, name)
        for s in fn.signals:
            if s in options and isinstance(options[s], str):
                _check_signal(ctx, model, options[s], f"metric {name!r}: {s}", path, name)
            elif s in options and not is_number(options[s]):
                raise ctx.error(f"metric {name!r}: {s} must be a signal name or a number",
                                 path, name)
        if "window" in options:
            w = options["window"]
            if not (isinstance(w, list) and 1 <= len(w) <= 2 and all(map(is_number, w))):
                raise ctx.error(f"metric {name!r}: window must be [t_from, t_to] (or "
                                 "[t_from]), in s", path, name)
        out.append(MetricSpec(name, fn.name, options, fn.outputs))
    return out

def _check_signal(ctx: FileContext, model: Any, sig: str, what: str, path: tuple[str, ...],
                  key: str) -> None:
    try:
        model.signal(sig)
    except DiagramError as e:
        raise ctx.error(f"{what}: {str(e).split(': ', 1)[-1]}", path, key) from None

def resolve_traces(ctx: FileContext, table: Mapping[str, dict[str, Any]], model: Any, t0: float,
                   t1: float) -> list[TraceSpec]:
    """The ``[traces]`` table: windowed reductions of signals over ``[t0, t1]``."""
    out = []
    for name, t in table.items():
        path = ("traces",)
        _check_signal(ctx, model, t["signal"], f"trace {name!r}: signal", path, name)
        minus = t.get("minus")
        if isinstance(minus, str):
            _check_signal(ctx, model, minus, f"trace {name!r}: minus", path, name)
        elif minus is not None and not is_number(minus):
            raise ctx.error(f"trace {name!r}: minus must be a signal name or a number",
                             path, name)
        width = t.get("window", 1.0)
        if not (is_finite_number(width) and width > 0):
            raise ctx.error(f"trace {name!r}: window must be a positive width in s", path,
                             name)
        if (t1 - t0) / width > MAX_SAMPLES:  # each window is a value of every case
            raise ctx.error(f"trace {name!r}: a window of {width!r} s over {t1 - t0:g} s gives "
                            f"more than {MAX_SAMPLES:.0e} windows (MAX_SAMPLES)", path, name)
        reduce = t.get("reduce", "max_abs")
        if reduce not in REDUCTIONS:
            raise ctx.error(f"trace {name!r}: reduce must be one of "
                             f"{', '.join(REDUCTIONS)}", path, name)
        out.append(TraceSpec(name, t["signal"], minus, float(width), reduce, t0, t1))
    return out

def resolve_criteria(ctx: FileContext, table: Mapping[str, dict[str, Any]], names: Sequence[str]
                     ) -> list[Criterion]:
    """The ``[criteria]`` table, each naming one of the metrics ``names``."""
    out = []
    for name, t in table.items():
        if t["metric"] not in names:
            raise ctx.error(f"criterion {name!r}: no metric {t['metric']!r}"
                             + suggest(str(t["metric"]), names)
                             + f"; the metrics are: {', '.join(names)}", ("criteria",), name)
        out.append(Criterion(name, t["metric"], t["op"], float(t["value"])))
    return out

def resolve_report(ctx: FileContext, t: Mapping[str, Any], names: Sequence[str],
                   criteria: Sequence[Criterion]) -> ReportSettings:
    """The ``[report]`` table (default: rank by the first criterion's metric)."""

    def metric_list(key: str, default: list[str]) -> tuple[str, ...]:
        v = t.get(key, default)
        items = [v] if isinstance(v, str) else v
        if not isinstance(items, list) or not all(isinstance(x, str) for x in items):
            raise ctx.error(f"{key} must be a metric name or a list of them", ("report",),
                             key)
        for x in items:
            if x not in names:
                raise ctx.error(f"{key}: no metric {x!r}" + suggest(x, names),
                                 ("report",), key)
        return tuple(items)

    default = list(dict.fromkeys(c.metric for c in criteria))[:1] or [names[0]]
    worst = metric_list("worst", default)
    n_worst = t.get("n_worst", 10)
    if not isinstance(n_worst, int) or isinstance(n_worst, bool) or n_worst < 1:
        raise ctx.error("n_worst must be a positive integer", ("report",), "n_worst")
    return ReportSettings(worst, n_worst, metric_list("sensitivity", list(worst)))
