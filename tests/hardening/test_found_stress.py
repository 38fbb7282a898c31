"""Found by the 200-case stress run of this round: a layout position too large for a float
(a traceback in ``check`` and ``run``); a campaign ``linspace`` of 10^9 points (a memory
error: the points were made before the case limit was checked); and a refused command-line
argument counted as an exit 2 that names nothing (argparse names the argument, which is
where the bad input is)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from blocksim.cli import main

DIAGRAMS = Path(__file__).resolve().parents[2] / "diagrams"


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_a_huge_integer_layout_position_is_refused_at_its_line(tmp_path, capsys):
    text = '[blocks.g]\ntype = "Gain"\nk = 2.0\n\n[layout]\ng = [0, 1e400]\n'
    f = write(tmp_path, "big.toml", text)
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert "big.toml: [layout] (line 6): layout position of 'g' must be [column, row]" in err


def test_a_refused_argument_counts_as_named():
    from tests.hardening.driver import names_an_argument

    assert names_an_argument("blocksim run: error: argument --t-end: 'nan' is not a finite "
                              "number\n")
    assert not names_an_argument("blocksim: error: something went wrong\n")


CAMPAIGN = """\
[campaign]
name = "many"
diagram = "servo.toml"

[sets.grid]
[sets.grid.vary]
"kp.k" = {{ linspace = [1.0, {hi}, {n}] }}
"""


@pytest.mark.parametrize(("hi", "n", "words"), [
    ("12.0", "1000000000", "linspace has n = 1000000000 points, more than the 10000000 cases"),
    ("1e400", "3", "must be [lo, hi, n] (finite numbers"),
])
def test_a_linspace_too_large_is_refused_before_it_is_made(tmp_path, monkeypatch, capsys, hi,
                                                           n, words):
    monkeypatch.chdir(tmp_path)
    shutil.copy(DIAGRAMS / "example_servo.toml", tmp_path / "servo.toml")
    camp = write(tmp_path, "camp.toml", CAMPAIGN.format(hi=hi, n=n))
    code = main(["sweep", str(camp), "--out", "o", "--workers", "0", "--no-plots",
                 "--progress", "never", "--limit", "2"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err and words in err
    assert "camp.toml: [sets.grid.vary] (line 7): 'kp.k'" in err


def test_a_diagram_name_too_long_for_the_file_system_names_the_campaign(tmp_path, monkeypatch,
                                                                        capsys):
    monkeypatch.chdir(tmp_path)
    text = (CAMPAIGN.format(hi="12.0", n="3").replace('"servo.toml"', '"' + "x" * 100_000 + '"')
            + '\n[metrics]\ny_end = { fn = "final", signal = "motor.y" }\n')
    camp = write(tmp_path, "camp.toml", text)
    code = main(["sweep", str(camp), "--out", "o", "--workers", "0", "--no-plots",
                 "--progress", "never", "--limit", "2"])
    err = capsys.readouterr().err
    assert code == 2, err[:300]
    assert "camp.toml: [campaign] (line 3): diagram file cannot be read: File name too long" \
        in err


TRACES = """\
[campaign]
name = "tr"
diagram = "servo.toml"
t_end = 2.0

[sets.grid]
[sets.grid.vary]
"kp.k" = {{ grid = [1.0, 2.0] }}

[metrics]
y_end = {{ fn = "final", signal = "motor.y" }}

[traces]
err = {{ signal = "err.y", window = {w} }}
"""


@pytest.mark.parametrize(("w", "words"), [
    ("5e-324", "a window of 5e-324 s over 2 s gives more than 1e+06 windows (MAX_SAMPLES)"),
    ("1e400", "window must be a positive width in s"),
])
def test_a_trace_window_too_small_or_too_large_is_refused(tmp_path, monkeypatch, capsys, w,
                                                          words):
    monkeypatch.chdir(tmp_path)
    shutil.copy(DIAGRAMS / "example_servo.toml", tmp_path / "servo.toml")
    camp = write(tmp_path, "camp.toml", TRACES.format(w=w))
    code = main(["sweep", str(camp), "--out", "o", "--workers", "0", "--no-plots",
                 "--progress", "never", "--limit", "2"])
    err = capsys.readouterr().err
    assert code == 2, err[:300]
    assert "Traceback" not in err
    assert f"camp.toml: [traces] (line 14): trace 'err': {words}" in err


@pytest.mark.parametrize(("env", "words"), [("0", "plain path: disabled (fast=False)"),
                                            ("off", "plain path: disabled (fast=False)")])
def test_blocksim_fast_in_the_environment_reaches_blocksim_run(tmp_path, monkeypatch, capsys,
                                                               env, words):
    # Without --fast/--no-fast the CLI forced "auto" over $BLOCKSIM_FAST, so the stress
    # mode's plain half ran on the compiled path too.
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("BLOCKSIM_FAST", env)
    shutil.copy(DIAGRAMS / "example_servo.toml", tmp_path / "servo.toml")
    code = main(["run", "servo.toml", "--t-end", "0.05", "--out", "o", "--progress", "never"])
    out = capsys.readouterr().out
    assert code == 0 and words in out, out


@pytest.mark.parametrize("fast", ["0", "1"])
def test_a_diagram_name_with_a_nul_runs(tmp_path, monkeypatch, capsys, fast):
    # A NUL in [diagram] name went into the generated code's file name: compile() raised
    # "embedded null character" (a traceback on the plain path). The name is only a label.
    f = write(tmp_path, "nul.toml", 'wires = ["c.y -> i.u"]\n\n[diagram]\n'
              'name = "pi\\u0000loop"\n\n[blocks.c]\ntype = "Constant"\nvalue = 1.0\n\n'
              '[blocks.i]\ntype = "Integrator"\n')
    monkeypatch.setenv("BLOCKSIM_FAST", fast)
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(f), "--t-end", "0.1", "--no-fast" if fast == "0" else "--fast",
                 "--progress", "never"]) == 0
    assert "Traceback" not in capsys.readouterr().err


# Found by this stop's 5,000-case stress run: an integer beyond the float range (Python's tomllib
# reads integers of any length) raised OverflowError in check, run and sweep. TOML's integers
# are 64-bit, so the file is refused where it is read, naming the line.
@pytest.mark.parametrize(("value", "line"), [
    ("1" + "0" * 400, 3), ("[1, -9_223_372_036_854_775_809]", 3), ("9223372036854775807", None)])
def test_an_integer_beyond_64_bits_is_refused_at_its_line(tmp_path, capsys, value, line):
    f = write(tmp_path, "huge.toml", f'[blocks.g]\ntype = "Constant"\nvalue = {value}\n')
    code = main(["check", str(f)])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if line is None:  # 2^63 - 1 is a TOML integer
        assert code == 0
        return
    assert code == 2
    assert f"huge.toml: [blocks.g] (line {line}): 'value': an integer of " in err
    assert "TOML integers are 64-bit" in err
    assert "0" * 40 not in err  # the value is described, not echoed


def test_a_campaign_or_a_set_value_beyond_64_bits_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    shutil.copy(DIAGRAMS / "example_servo.toml", tmp_path / "servo.toml")
    write(tmp_path, "c.toml", CAMPAIGN.format(hi="1" + "0" * 30, n="3"))
    assert main(["sweep", "c.toml"]) == 2
    assert """c.toml: [sets.grid.vary."kp.k"] (line 7): 'linspace': an integer of 31 digits""" \
        in capsys.readouterr().err
    assert main(["run", "servo.toml", "--set", "kp.k=" + "1" * 30]) == 2
    assert "an integer of 30 digits" in capsys.readouterr().err


def test_an_unknown_top_level_key_lists_the_known_ones_once(tmp_path, capsys):
    f = write(tmp_path, "typo.toml", '[connections]\na = 1\n')
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err
    assert "unknown top-level table or key 'connections'; known: " in err
    assert err.count(" blocks,") == 1


# Found by a 400-case stress run (seed 12) on the stiff example: atol = 5e-324 made scipy's
# Radau difference Jacobian infinite and its lu_factor raise ValueError, a traceback on the
# plain path; it is a failed run (exit 1, the partial result kept) on both paths.
@pytest.mark.parametrize("path", ["--no-fast", "--fast"])
def test_a_solver_that_raises_inside_its_step_is_a_failed_run(tmp_path, monkeypatch, capsys,
                                                              path):
    if path == "--fast":
        pytest.importorskip("numba")
    text = (DIAGRAMS / "examples" / "van_der_pol.toml").read_text()
    assert "\natol = 1e-6\n" in text
    f = write(tmp_path, "vdp.toml", text.replace("\natol = 1e-6\n", "\natol = 5e-324\n"))
    monkeypatch.chdir(tmp_path)
    code = main(["run", str(f), path, "--t-end", "10", "--out", "o", "--progress", "never"])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err, err
    assert "vdp.toml" in err and "simulation failed" in err
    assert (tmp_path / "o" / "failed.npz").exists()


@pytest.mark.parametrize("fast", [False, True])
def test_a_non_finite_diagram_jacobian_fails_the_run_on_both_radau_paths(fast):
    # the diagram's Jacobian reaches scipy's lu_factor (or the compiled loop's check of it)
    import numpy as np

    import blocksim as bs
    from bench.parts.stiff import VdpAccel, vdp_diagram

    if fast:
        pytest.importorskip("numba")

    class InfiniteJacobian(VdpAccel):
        def jacobian(self, t, x, u, p):
            return {"dy_du": np.array([[np.inf, 1.0]])}

    d = vdp_diagram(10.0)
    d.blocks["acc"] = InfiniteJacobian(10.0)
    with pytest.raises(bs.SimulationError, match="Radau failed at t = 0 s: array must not "
                                                 "contain infs or NaNs") as e:
        bs.simulate(d.build(), 1.0, solver="Radau", fast=fast)
    assert e.value.result is not None
