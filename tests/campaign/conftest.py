"""Shared pieces of the campaign tests: a tiny diagram and campaign files written to tmp_path.

The diagram is a first-order loop (about 200 RK4 steps per run) with an Expression that
produces NaN when its parameter ``c`` is not positive: the deliberately failing draw.
"""

from __future__ import annotations

import textwrap
from collections.abc import Callable
from pathlib import Path

import pytest

TINY = """\
wires = ["ref.y -> err.u1", "plant.y -> err.u2", "err.y -> k.u", "k.y -> f.u",
         "f.y -> plant.u"]

[diagram]
name = "tiny"

[parameters]
tau = 0.5

[blocks.ref]
type = "Step"
t_step = 0.1

[blocks.err]
type = "Sum"
signs = "+-"

[blocks.k]
type = "Gain"
k = 2.0

[blocks.f]
type = "Expression"
expr = "u if c > 0 else 1e308*10 - 1e308*10"   # NaN (inf - inf) when c <= 0
inputs = { u = 1 }
params = { c = 1.0 }

[blocks.plant]
type = "LTI"
num = [1.0]
den = ["${tau}", 1.0]

[solver]
method = "rk4"
dt = 0.01
t_end = 2.0
log_dt = 0.05
"""

#: Metrics, a trace and criteria every test campaign shares (all pass for gains 1..4).
COMMON = """\
[metrics]
e_peak = { fn = "max_abs", signal = "err.y", window = [0.5, 2.0] }
y_end = { fn = "final", signal = "plant.y" }
e_rms = { fn = "rms", signal = "err.y" }

[traces]
err = { signal = "err.y", window = 0.25 }

[criteria]
"error after 0.5 s below 0.6" = { metric = "e_peak", op = "<", value = 0.6 }
"ends above 0.4" = { metric = "y_end", op = ">", value = 0.4 }
"""

#: 24 cases: 16 uniform draws of the gain and the time constant, 4 sign corners of the gain
#: and the Expression parameter around nominal, 3 values of the file parameter tau, nominal.
BASIC = """\
[campaign]
name = "basic"
diagram = "tiny.toml"
seed = 7
chunk_size = 5

[sets.draws]
count = 16
[sets.draws.vary]
"k.k" = { uniform = [1.0, 4.0] }
"plant.A" = { uniform = [-0.1, 0.1], apply = "offset" }

[sets.corners]
[sets.corners.vary]
"k.k" = { sign = 0.25, apply = "relative" }
"f.c" = { sign = 0.5, apply = "offset" }

[sets.tau]
[sets.tau.vary]
tau = { grid = [0.3, 0.5, 0.8] }

[sets.nominal]
"""


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    """The tiny diagram file in tmp_path."""
    p = tmp_path / "tiny.toml"
    p.write_text(TINY)
    return p


@pytest.fixture
def write_campaign(tmp_path: Path, tiny: Path) -> Callable[..., Path]:
    """``write_campaign(body, name="camp.toml", common=True)``: a campaign file next to the
    tiny diagram (``common`` appends the shared metrics, trace and criteria)."""

    def write(body: str, name: str = "camp.toml", common: bool = True) -> Path:
        p = tmp_path / name
        p.write_text(textwrap.dedent(body) + ("\n" + COMMON if common else ""))
        return p

    return write
