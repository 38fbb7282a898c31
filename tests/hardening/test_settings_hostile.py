"""Run settings, ``[run]`` options and expressions that ``check`` used to accept and ``run``
crashed on (or ran for ever), tried as a hostile user would: each is now refused before
anything runs, with the setting, option or expression named, and from the command line with
exit 2 naming the file and the line.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from blocksim import cli
from blocksim.errors import DiagramError
from blocksim.files import DiagramFile, register_runner
from blocksim.files.blocktypes import RunOption
from blocksim.files.kinds import BoolKind
from blocksim.library import Expression
from blocksim.run.settings import MAX_SAMPLES, MAX_STEPS, RunSettings, SettingError

ROOT = Path(__file__).resolve().parents[2]

DIAGRAM = """\
wires = ["c.y -> i.u"]

[blocks.c]
type = "Constant"
value = 1.0

[blocks.i]
type = "Integrator"

[solver]
method = "rk4"
dt = 1e-3
t_end = 1.0
"""


def main(capsys, *args: str, cwd: Path | None = None, monkeypatch=None) -> tuple[int, str]:
    if cwd is not None:
        monkeypatch.chdir(cwd)
    try:
        code = cli.main(list(args))
    except SystemExit as e:
        code = int(e.code or 0)
    out = capsys.readouterr()
    assert "Traceback" not in out.out + out.err
    return code, out.err


def with_solver(text: str, **values: object) -> str:
    """``DIAGRAM`` with the ``[solver]`` keys ``values`` replaced (or added at the end)."""
    lines = text.splitlines()
    for key, v in values.items():
        new = f"{key} = {v}"
        for i, line in enumerate(lines):
            if line.startswith(f"{key} ="):
                lines[i] = new
                break
        else:
            lines.append(new)
    return "\n".join(lines) + "\n"


def line_of(text: str, start: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), 1) if line.startswith(start))


# -- RunSettings.check: one place for every limit ----------------------------------------------
@pytest.mark.parametrize("fields, setting, words", [
    ({"dt": 1e-300}, "dt", "MAX_STEPS"),
    ({"log_dt": 5e-324}, "dt", "log interval"),        # dt longer than the log interval
    ({"log_dt": 5e-324, "solver": "RK45"}, "log_dt", "MAX_SAMPLES"),
    ({"t_start": -1e308}, "dt", "MAX_STEPS"),
    ({"t_start": -1e308, "t_end": 1e308}, "t_end", "finite number of seconds"),
    ({"t_end": 1e-300}, "dt", "longer than the horizon"),
    ({"t_end": 1e308, "dt": 1e300}, "dt", "MAX_STEPS"),
    ({"t_end": float(9223372036854775807)}, "dt", "MAX_STEPS"),
    ({"solver": "RK45", "max_step": 1e-300}, "max_step", "MAX_STEPS"),
    ({"solver": "RK45", "log_dt": 1e-9}, "log_dt", "MAX_SAMPLES"),
    ({"solver": "RK45", "t_start": 1e6, "t_end": 1e6 + 1e-9}, "t_end", "time resolution"),
    ({"dt": 10.0, "log_dt": 0.01, "t_end": 100.0}, "dt", "log_dt (0.01)"),
    ({"dt": 10.0}, "dt", "longer than the horizon"),
    ({"dt": math.nan}, "dt", "finite"),
    ({"t_end": math.inf}, "t_end", "finite"),
    ({"rtol": 0.0, "solver": "RK45"}, "rtol", "positive"),
    ({"breakpoints": (math.inf,)}, "breakpoints", "finite"),
])
def test_check_refuses_what_run_cannot_honour(fields, setting, words):
    s = RunSettings(**{"t_end": 1.0, **fields})
    with pytest.raises(SettingError) as err:
        s.check()
    assert err.value.setting == setting and words in str(err.value), str(err.value)


def test_limits_are_stated_and_ordinary_runs_pass():
    assert MAX_STEPS == 10**7 and MAX_SAMPLES == 10**6
    RunSettings(t_end=300.0, dt=1e-4, log_dt=0.01).check()       # 3e6 steps: the bench
    RunSettings(solver="RK45", t_end=300.0, max_step=1e-3).check()
    RunSettings(t_end=1e-300, solver="RK45").check()              # tiny but resolvable
    RunSettings(t_end=None).check(horizon=False)
    with pytest.raises(SettingError, match="no horizon"):
        RunSettings(t_end=None).check()


def test_simulate_refuses_before_running():
    from blocksim import simulate

    d = DiagramFile.parse(DIAGRAM).build()
    with pytest.raises(DiagramError, match="MAX_STEPS"):
        simulate(d, 1e308, dt=1e300)
    with pytest.raises(DiagramError, match="max_step"):
        simulate(d, 1.0, solver="RK45", max_step=1e-300)


# -- the file's [solver] table: exit 2, file and line -------------------------------------------
@pytest.mark.parametrize("values, key", [
    ({"dt": "1e-300"}, "dt"), ({"log_dt": "5e-324"}, "dt"), ({"t_start": "-1e308"}, "dt"),
    ({"t_end": "1e-300"}, "dt"), ({"dt": "1e-9"}, "dt"),
    ({"method": '"RK45"', "max_step": "1e-300"}, "max_step"),
    ({"t_end": "1" + "0" * 400}, "t_end"), ({"breakpoints": "[1" + "0" * 400 + "]"}, "breakpoints"),
])
def test_check_command_refuses_solver_settings(tmp_path, capsys, monkeypatch, values, key):
    text = with_solver(DIAGRAM, **values)
    (tmp_path / "d.toml").write_text(text)
    code, err = main(capsys, "check", "d.toml", cwd=tmp_path, monkeypatch=monkeypatch)
    assert code == 2 and "d.toml" in err and f"(line {line_of(text, key + ' =')})" in err, err


@pytest.mark.parametrize("args, words", [
    (["--t-end", "1e308", "--dt", "1e300"], "MAX_STEPS"),
    (["--t-end", "1e-300"], "longer than the horizon"),
    (["--dt", "10", "--t-end", "100"], "log_dt"),      # the file logs every 0.01 s
    (["--dt", "10"], "longer than the horizon"),
])
def test_run_command_refuses_extreme_options(tmp_path, capsys, monkeypatch, args, words):
    (tmp_path / "d.toml").write_text(with_solver(DIAGRAM, log_dt="0.01"))
    code, err = main(capsys, "run", "d.toml", "--out", "o", *args, cwd=tmp_path,
                     monkeypatch=monkeypatch)
    assert code == 2 and "d.toml" in err and words in err, err
    assert not (tmp_path / "o").exists()


CAMPAIGN = """\
[campaign]
diagram = "d.toml"
t_end = {t_end}

[sets.grid.vary]
"c.value" = {{ grid = [1.0, 2.0] }}

[metrics]
top = {{ fn = "max_abs", signal = "i.y" }}
"""


@pytest.mark.parametrize("t_end, words", [("9223372036854775807", "MAX_STEPS"),
                                          ("1e400", "finite"),
                                          ("1" + "0" * 400, "TOML integers are 64-bit")])
def test_campaign_horizon_refused(tmp_path, capsys, monkeypatch, t_end, words):
    (tmp_path / "d.toml").write_text(DIAGRAM)
    (tmp_path / "c.toml").write_text(CAMPAIGN.format(t_end=t_end))
    code, err = main(capsys, "sweep", "c.toml", "--out", "o", "--workers", "0", cwd=tmp_path,
                     monkeypatch=monkeypatch)
    assert code == 2 and "c.toml" in err and "(line 3)" in err and words in err, err


# -- [run] options: declared by the runner, checked by check and run ----------------------------
RUN_DIAGRAM = DIAGRAM + '\n[run]\nrunner = "ahv.main_job"\n'


@pytest.mark.parametrize("option, words", [
    ('lambdas = ["x"]', "expected a list of numbers"),
    ("lambdas = 5", "expected a list of numbers"),
    ("lambdas = [[5.0]]", "expected a list of numbers"),
    ("lambdas = []", "at least one"),
    ("lambdas = [nan]", "finite"),
    ("lambdas = [5, 5.0]", "twice"),
    ('figures = "no"', "expected a boolean"),
    ("figures = 0", "expected a boolean"),
    ("lambda = [5.0]", "has no option 'lambda' (did you mean 'lambdas'?)"),
])
def test_run_table_checked_by_check(tmp_path, capsys, monkeypatch, option, words):
    text = RUN_DIAGRAM + option + "\n"
    (tmp_path / "d.toml").write_text(text)
    code, err = main(capsys, "check", "d.toml", cwd=tmp_path, monkeypatch=monkeypatch)
    key = option.split(" ")[0]
    assert code == 2 and "d.toml: [run]" in err and words in err, err
    assert f"(line {line_of(text, key + ' =')})" in err, err
    code, err = main(capsys, "run", "d.toml", "--out", "o", cwd=tmp_path,
                     monkeypatch=monkeypatch)
    assert code == 2 and words in err and not (tmp_path / "o").exists(), err


def test_run_options_defaults_and_undeclared_runners(tmp_path):
    spec = DiagramFile.parse(RUN_DIAGRAM + "figures = false\n")
    assert spec.runner_options() == {"figures": False, "lambdas": [5.0, 10.0, 15.0]}

    def job(spec, out_dir, **kw):
        return 0

    register_runner("test.hostile_declared", job, replace=True,
                    options={"figures": RunOption(BoolKind(), True)})
    register_runner("test.hostile_free", job, replace=True)
    base = DIAGRAM + '\n[run]\nrunner = "test.hostile_{}"\nlevels = [1]\n'
    with pytest.raises(DiagramError, match="has no option 'levels'"):
        DiagramFile.parse(base.format("declared")).build()
    free = DiagramFile.parse(base.format("free"))
    free.build()
    assert free.runner_options() == {"levels": [1]}
    with pytest.raises(DiagramError, match="RunOption"):
        register_runner("test.hostile_bad", job, options={"figures": True})


# -- Expression: arity and indexing at build time -----------------------------------------------
@pytest.mark.parametrize("expr, inputs, words", [
    ("min()", "{}", "min() takes 2 arguments, got 0"),
    ("clip(e)", "{}", "clip() takes 3 arguments, got 1"),
    ("max(u, 1, 2)", "{ u = 1 }", "max() takes 2 arguments, got 3"),
    ("sin(u, u)", "{ u = 1 }", "sin() takes 1 argument, got 2"),
    ("e[0]", "{ e = 1 }", "e[0] indexes 'e', which is a scalar"),
    ("t[0]", "{}", "which is a scalar"),
    ("u[3]", "{ u = 3 }", "index 3 of 'u' is out of range"),
    ("u[-4]", "{ u = 3 }", "index -4 of 'u' is out of range"),
])
def test_expression_arity_and_indexing_refused_by_check(tmp_path, capsys, monkeypatch, expr,
                                                         inputs, words):
    text = (f'[blocks.f]\ntype = "Expression"\nexpr = "{expr}"\ninputs = {inputs}\n'
            "[solver]\nt_end = 1.0\n")
    (tmp_path / "d.toml").write_text(text)
    code, err = main(capsys, "check", "d.toml", cwd=tmp_path, monkeypatch=monkeypatch)
    assert code == 2 and "d.toml" in err and "blocks.f" in err and words in err, err
    assert repr(expr) in err, err


def test_expression_valid_forms_still_build():
    Expression("u[-3] + u[2] + max(u[0], 1) + clip(t, 0, 1) + atan2(t, 1)", inputs={"u": 3})
    Expression("where(t > 1, hypot(t, 2), min(t, 3))")
