"""The new expression constructs (indexing, computed indices, interp tables, and/or/not)
tried as a hostile user would: ``blocksim check`` refuses each bad form with exit 2, naming
the file, the block and the expression, and never a traceback; computed indices that run out
of range clamp, and a NaN index is a simulation failure naming the block, with the partial
result kept (exit 1), on the plain and the compiled path alike.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from blocksim import SimulationResult, cli

DIAGRAM = """\
wires = ["c.y -> f.u", "f.y -> i.u"]

[blocks.c]
type = "Constant"
value = [1.0, 2.0, 3.0]

[blocks.f]
type = "Expression"
expr = {expr}
inputs = {{ u = 3 }}
params = {params}

[blocks.i]
type = "Integrator"
x0 = {x0}

[solver]
method = "rk4"
dt = 0.01
t_end = 0.1
"""


def write(tmp_path: Path, expr: str, params: str = "{ tab = [0.0, 1.0, 4.0] }",
          n_out: int = 1) -> Path:
    x0 = "0.0" if n_out == 1 else str([0.0] * n_out)
    path = tmp_path / "d.toml"
    path.write_text(DIAGRAM.format(expr=expr, params=params, x0=x0))
    return path


def main(capsys, monkeypatch, cwd: Path, *args: str) -> tuple[int, str]:
    monkeypatch.chdir(cwd)
    try:
        code = cli.main(list(args))
    except SystemExit as e:
        code = int(e.code or 0)
    out = capsys.readouterr()
    assert "Traceback" not in out.out + out.err
    return code, out.err


@pytest.mark.parametrize("expr, params, words", [
    ("u[99999999999999999999999999]", None, "is out of range: it has 3 elements"),
    ("u[-99999999999]", None, "index -99999999999 of 'u' is out of range"),
    ("tab[3]", None, "index 3 of 'tab' is out of range"),
    ("\uff55[5]", None, "index 5 of 'u' is out of range"),        # full-width u: NFKC is u
    ("not u", None, "'u' is a vector of 3 elements"),
    ("u + 1", None, "'u' is a vector of 3 elements"),
    ("u[u]", None, "'u' is a vector of 3 elements"),
    ("tab[tab]", None, "'tab' is a vector of 3 elements"),
    ("u[0:2]", None, "a slice of 'u'"),
    ("u[::-1]", None, "a slice of 'u'"),
    ("u[1.5]", None, "is not a whole number"),
    ("u[True]", None, "the literal True"),
    ("u[...]", None, "the literal Ellipsis"),
    ("u[0, 1]", None, "a Tuple node"),
    ("u[[0]]", None, "a List node"),
    ("u[__import__('os')]", None, "calling '__import__'"),
    ("u[(x := 1)]", None, "a NamedExpr node"),
    ("u[lambda: 0]", None, "a Lambda node"),
    ("u[f'{t}']", None, "a JoinedStr node"),
    ("u[().__class__]", None, "attribute access '.__class__'"),
    ("u.__getitem__(0)", None, "calling something other than a plain function name"),
    ("interp(t, u, u)", None, "breakpoints xs of interp(x, xs, ys) must be the name of a vector "
                              "parameter"),
    ("interp(t, tab, bad)", "{ tab = [0.0, 1.0, 4.0], bad = [1.0, 2.0] }", "tables of equal"),
    ("interp(t, bad, tab)", "{ tab = [0.0, 1.0, 4.0], bad = [2.0, 1.0, 0.0] }",
     "strictly increasing"),
    ("interp(t, tab, tab, tab)", None, "interp() takes 3 arguments, got 4"),
    ("tab[0]", "{ tab = [[1.0, 2.0], [3.0, 4.0]] }", "expected"),
    ("tab[0]", "{ tab = [] }", "non-empty"),
    ("'not ' * 3", None, "the literal 'not '"),
    ("not " * 3000 + "t", None, "nested too deeply"),
    ("t < " * 400 + "t and not (u[0] or u[-1])", None, None),   # long but flat: accepted
])
def test_check_refuses_bad_indexing_and_tables(tmp_path, capsys, monkeypatch, expr, params,
                                               words):
    path = write(tmp_path, f'"{expr}"', params or "{ tab = [0.0, 1.0, 4.0] }")
    code, err = main(capsys, monkeypatch, tmp_path, "check", path.name)
    if words is None:
        assert code == 0, err
        return
    assert code == 2, err
    assert "d.toml" in err and ("blocks.f" in err or "block 'f'" in err), err
    assert words in err, err


@pytest.mark.parametrize("fast", ["--no-fast", "--fast"])
def test_computed_indices_clamp_and_a_nan_index_fails_naming_the_block(tmp_path, capsys,
                                                                       monkeypatch, fast):
    if fast == "--fast":
        pytest.importorskip("numba")
    # An infinite, a hugely negative and a huge index clamp to the ends; the fourth index is
    # 0 until t = 0.05, then NaN (sqrt of a negative number): a NaN value, so the run fails
    # (exit 1) naming the block, and keeps the result up to there.
    path = write(tmp_path, '["u[1e308*1e308*(t + 1)]", "u[-1e308*(t + 1)]", "tab[1e308*10]", '
                 '"u[sqrt(0.05 - t)]"]', n_out=4)
    code, err = main(capsys, monkeypatch, tmp_path, "run", path.name, "--out", "out", fast)
    assert code == 1, err
    assert "block 'f'" in err and "non-finite" in err and "t = 0.05" in err, err
    res = SimulationResult.load(tmp_path / "out" / "failed.npz")
    assert len(res) >= 5 and res.t[-1] == pytest.approx(0.05)
    assert np.all(res["f.y"] == [3.0, 1.0, 4.0, 1.0])
