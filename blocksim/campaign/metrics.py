"""Metric functions for campaigns: a registry by name, and the generic built-in ones.

A campaign file names the metrics it computes per run::

    [metrics]
    e_peak = { fn = "max_abs", signal = "err.y", window = [1.0, 20.0] }
    ise    = { fn = "final", signal = "ise.y" }
    ahv    = { fn = "ahv.scenario" }            # registered by ahv_blocks: many values

A metric function is ``fn(run: RunData, **options) -> float`` or, when it was registered with
``outputs=(...)``, a mapping with exactly those keys (one value each, named
``<entry>.<key>`` in the results). Its keyword parameters are the options a campaign file may
give; they are checked against the signature when the file is loaded, so a misspelt option is
an error before anything runs. Options listed in ``signals=`` must name logged signals of the
model (checked too).

Applications register theirs with :func:`register_metric` (ahv_blocks does it from its
``blocksim.blocks`` entry point, so ``ahv.*`` names resolve like ``ahv.*`` block types).
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from blocksim.errors import DiagramError, suggest

if TYPE_CHECKING:  # pragma: no cover - typing only
    from blocksim.compile import CompiledModel
    from blocksim.run.results import SimulationResult


@dataclass
class RunData:
    """What a metric function sees of one finished run.

    Attributes:
        result: the run's :class:`~blocksim.run.results.SimulationResult` (every signal logged).
        model: the compiled model it ran on (its defaults, not the case's values: read
            those with :meth:`param`).
        case: the :class:`~blocksim.campaign.spec.Case` (its index, set and values).
        P: the parameter vector this run used.
        cache: shared by the metric functions of this run, so that several of them can reuse
            one expensive intermediate (e.g. a column table) without recomputing it.
    """

    result: SimulationResult
    model: CompiledModel
    case: Any
    P: np.ndarray
    cache: dict[str, Any] = field(default_factory=dict)

    def param(self, name: str) -> np.ndarray:
        """The value of parameter ``block.param`` in this run."""
        self.model.get_param(name)  # an unknown name raises the DiagramError naming it
        sl, shape = self.model.param_slices[name]
        return self.P[sl].reshape(shape).copy()


@dataclass(frozen=True)
class MetricFunction:
    """A registered metric function and what the registry knows of its signature."""

    name: str
    fn: Callable[..., Any]
    outputs: tuple[str, ...] | None
    signals: tuple[str, ...]
    options: dict[str, bool]  # option name -> required
    var_keyword: bool
    doc: str
    origin: str

    def check_options(self, options: Mapping[str, Any]) -> str | None:
        """The first problem with ``options`` (unknown or missing), or ``None``."""
        for k in options:
            if k not in self.options and not self.var_keyword:
                known = ", ".join(self.options) or "none"
                return (f"metric function {self.name!r} has no option {k!r}"
                        + suggest(k, self.options, list_known=False) + f"; its options: {known}")
        for k, required in self.options.items():
            if required and k not in options:
                return f"metric function {self.name!r} needs the option {k!r}"
        return None


_metrics: dict[str, MetricFunction] = {}
_origin = "user"


def register_metric(name: str, fn: Callable[..., Any], *,
                    outputs: Sequence[str] | None = None, signals: Sequence[str] = (),
                    doc: str | None = None, replace: bool = False) -> MetricFunction:
    """Register a metric function under ``name`` (an identifier, dots allowed).

    Args:
        fn: ``fn(run: RunData, **options)``; returns a float, or a mapping with the keys
            ``outputs`` when those are given.
        outputs: names of the values a multi-valued function returns (fixed in advance, so a
            campaign's criteria can be checked before anything runs).
        signals: the options that name signals (checked against the model at load time).
        doc: one line for listings (default: the docstring's first line).
        replace: allow re-registering ``name`` with another function. Registering the same
            function twice is a no-op (plugins may be loaded twice).
    """
    if not isinstance(name, str) or not all(p.isidentifier() for p in name.split(".")):
        raise DiagramError(f"metric name {name!r} is not an identifier (dots allowed)")
    old = _metrics.get(name)
    if old is not None and old.fn is fn:
        return old
    if old is not None and not replace:
        raise DiagramError(f"metric {name!r} is already registered (by {old.origin}); pass "
                           "replace=True to override")
    sig = inspect.signature(fn)
    params = list(sig.parameters.values())
    if not params or params[0].kind not in (params[0].POSITIONAL_ONLY,
                                            params[0].POSITIONAL_OR_KEYWORD):
        raise DiagramError(f"metric {name!r}: {fn!r} must take the run data as its first "
                           "positional parameter")
    options = {p.name: p.default is inspect.Parameter.empty for p in params[1:]
               if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)}
    var_kw = any(p.kind is p.VAR_KEYWORD for p in params)
    for s in signals:
        if s not in options:
            raise DiagramError(f"metric {name!r}: signal option {s!r} is not a parameter of "
                               f"{fn!r}")
    outs = None if outputs is None else tuple(str(o) for o in outputs)
    if outs is not None and (not outs or len(set(outs)) != len(outs)):
        raise DiagramError(f"metric {name!r}: outputs must be distinct names, got {outs!r}")
    text = doc if doc is not None else (inspect.cleandoc(fn.__doc__ or "").splitlines()
                                        or [""])[0]
    origin = _origin
    if origin == "user":
        from blocksim.files import registry

        # Registered from a plugin's entry point: say which plugin, as block types do.
        origin = registry.current_origin()
    entry = MetricFunction(name, fn, outs, tuple(signals), options, var_kw, text, origin)
    _metrics[name] = entry
    return entry


def get_metric(name: str) -> MetricFunction:
    """The registered metric function ``name``; loads the plugins when it is not known yet."""
    if name not in _metrics:
        from blocksim.files import registry

        # Applications register their metrics from their blocksim.blocks entry point.
        registry.load_plugins()
    if name not in _metrics:
        raise DiagramError(f"unknown metric function {name!r}" + suggest(name, _metrics)
                           + f"; registered: {', '.join(sorted(_metrics))}")
    return _metrics[name]


def metric_functions() -> dict[str, MetricFunction]:
    """All registered metric functions (plugins loaded), by name."""
    from blocksim.files import registry

    registry.load_plugins()
    return dict(sorted(_metrics.items()))


# -- helpers for metric functions -----------------------------------------------------------------
def series(run: RunData, signal: str, minus: str | float | None = None) -> tuple[np.ndarray,
                                                                                 np.ndarray]:
    """``(t, y)`` of a logged signal (``y`` of shape ``(len(t), n)``), minus another signal
    or a constant when ``minus`` is given."""
    r = run.result
    y = np.asarray(r[signal], dtype=float).reshape(len(r.t), -1)
    if minus is not None:
        if isinstance(minus, str):
            m = np.asarray(r[minus], dtype=float).reshape(len(r.t), -1)
            if m.shape[1] not in (1, y.shape[1]):
                raise ValueError(f"minus={minus!r} has {m.shape[1]} elements, {signal!r} has "
                                 f"{y.shape[1]}")
            y = y - m
        else:
            y = y - float(minus)
    return r.t, y


def window_mask(t: np.ndarray, window: Sequence[float] | None) -> np.ndarray:
    """Samples with ``window[0] <= t <= window[1]`` (all of them without a window)."""
    if window is None:
        return np.ones(t.shape, dtype=bool)
    lo, hi = float(window[0]), float(window[1]) if len(window) > 1 else math.inf
    return (t >= lo) & (t <= hi)


def _windowed(run: RunData, signal: str, minus: Any, window: Any) -> np.ndarray:
    t, y = series(run, signal, minus)
    return y[window_mask(t, window)]


# -- built-in metrics -----------------------------------------------------------------------------
def max_abs(run: RunData, *, signal: str, minus: str | float | None = None,
            window: Sequence[float] | None = None) -> float:
    """Largest ``|signal - minus|`` over the window (all elements of a vector signal)."""
    y = _windowed(run, signal, minus, window)
    return float(np.max(np.abs(y))) if y.size else math.nan


def max_value(run: RunData, *, signal: str, minus: str | float | None = None,
              window: Sequence[float] | None = None) -> float:
    """Largest value of ``signal - minus`` over the window."""
    y = _windowed(run, signal, minus, window)
    return float(np.max(y)) if y.size else math.nan


def min_value(run: RunData, *, signal: str, minus: str | float | None = None,
              window: Sequence[float] | None = None) -> float:
    """Smallest value of ``signal - minus`` over the window."""
    y = _windowed(run, signal, minus, window)
    return float(np.min(y)) if y.size else math.nan


def mean(run: RunData, *, signal: str, minus: str | float | None = None,
         window: Sequence[float] | None = None) -> float:
    """Mean of ``signal - minus`` over the window's samples."""
    y = _windowed(run, signal, minus, window)
    return float(np.mean(y)) if y.size else math.nan


def rms(run: RunData, *, signal: str, minus: str | float | None = None,
        window: Sequence[float] | None = None) -> float:
    """Root mean square of ``signal - minus`` over the window's samples."""
    y = _windowed(run, signal, minus, window)
    return float(np.sqrt(np.mean(np.square(y)))) if y.size else math.nan


def final(run: RunData, *, signal: str, minus: str | float | None = None) -> float:
    """Value of ``signal - minus`` at the last sample (a scalar signal or one element)."""
    _, y = series(run, signal, minus)
    if y.shape[1] != 1:
        raise ValueError(f"final: {signal!r} has {y.shape[1]} elements; select one "
                         f"({signal}[0])")
    return float(y[-1, 0])


def settling_time(run: RunData, *, signal: str, tol: float, after: float = 0.0,
                  minus: str | float | None = None) -> float:
    """Time from ``after`` until ``|signal - minus| <= tol`` for good.

    0 when it never leaves the band after ``after``; ``inf`` when it is outside at the end.
    """
    t, y = series(run, signal, minus)
    outside = np.nonzero((t >= after) & np.any(np.abs(y) > tol, axis=1))[0]
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last == len(t) - 1:
        return math.inf
    return float(t[last + 1] - after)


def _register_builtins() -> None:
    global _origin
    _origin = "built-in"
    try:
        sig = ("signal", "minus")
        register_metric("max_abs", max_abs, signals=sig)
        register_metric("max", max_value, signals=sig)
        register_metric("min", min_value, signals=sig)
        register_metric("mean", mean, signals=sig)
        register_metric("rms", rms, signals=sig)
        register_metric("final", final, signals=sig)
        register_metric("settling_time", settling_time, signals=sig)
    finally:
        _origin = "user"


_register_builtins()

__all__ = ["MetricFunction", "RunData", "get_metric", "metric_functions", "register_metric",
           "series", "window_mask"]
