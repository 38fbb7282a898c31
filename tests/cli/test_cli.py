"""The ``blocksim`` command line, run as ``python -m blocksim`` in a subprocess.

Every command and every exit code: 0 ok, 2 bad input, 1 simulation failure (partial result
saved next to, never over, the files of a good run).
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from blocksim import cli
from blocksim.cli.run import write_outputs
from blocksim.run.results import SimulationResult

ROOT = Path(__file__).resolve().parents[2]
SERVO = ROOT / "diagrams" / "example_servo.toml"
SUB = ROOT / "diagrams" / "example_sub.toml"

NAN = """\
wires = ["f.y -> i.u"]

[diagram]
name = "blowup"

[blocks.f]
type = "Expression"
expr = "sqrt(1 - t)"     # NaN from t = 1 on

[blocks.i]
type = "Integrator"

[solver]
method = "rk4"
dt = 0.01
t_end = 3.0
"""


def run(*args: str, cwd: Path, extra_path: Path | None = None, timeout: float = 120):
    env = dict(os.environ)
    paths = [str(ROOT)] + ([str(extra_path)] if extra_path else [])
    env["PYTHONPATH"] = os.pathsep.join(paths + [env.get("PYTHONPATH", "")])
    env["MPLBACKEND"] = "Agg"
    return subprocess.run([sys.executable, "-m", "blocksim", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def main(capsys, *args: str) -> tuple[int, str, str]:
    """The same command in this process (for the many argument variations: fast)."""
    try:
        code = cli.main(list(args))
    except SystemExit as e:  # argparse: --help, --version, usage errors
        code = int(e.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_help(tmp_path, capsys):
    p = run("--help", cwd=tmp_path)
    assert p.returncode == 0
    for cmd in ("check", "run", "graph", "linearize", "types", "Exit codes"):
        assert cmd in p.stdout
    for cmd in ("check", "run", "graph", "linearize", "types"):
        code, out, _ = main(capsys, cmd, "--help")
        assert code == 0 and "usage: blocksim " + cmd in out
    code, out, _ = main(capsys, "--version")
    assert code == 0 and out.startswith("blocksim ")


def test_bad_arguments_exit_2(tmp_path, capsys):
    assert run(cwd=tmp_path).returncode == 2
    assert main(capsys, "frobnicate")[0] == 2
    code, _, err = main(capsys, "run", str(SERVO), "--t-end", "soon")
    assert code == 2 and "not a number" in err


def test_check_ok(tmp_path, capsys):
    p = run("check", str(SERVO), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    line = p.stdout.strip()
    assert len(line.splitlines()) == 1
    for word in ("ok", "9 blocks", "9 wires", "3 states", "9 calls in the execution order"):
        assert word in line
    code, out, _ = main(capsys, "check", str(SUB), "--param-set", "fast", "--set", "Ki=0.5")
    assert code == 0 and "pi_loop" in out and "ok" in out


def test_check_bad_file_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SERVO.read_text().replace('type = "Gain"', 'type = "Gian"'))
    p = run("check", "bad.toml", cwd=tmp_path)
    assert p.returncode == 2
    assert "bad.toml: [blocks.kp] (line" in p.stderr and "did you mean 'Gain'" in p.stderr
    assert "Traceback" not in p.stderr

def test_check_more_bad_files(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = main(capsys, "check", "missing.toml")
    assert code == 2 and "no such diagram file" in err
    (tmp_path / "syntax.toml").write_text("[blocks\n")
    code, _, err = main(capsys, "check", "syntax.toml")
    assert code == 2 and "syntax.toml: line 1" in err


def test_run_writes_results(tmp_path):
    p = run("run", str(SERVO), "--param-set", "aggressive", "--set", "dist_amp=0.05",
            "--set", "ref.t_step=0.5", "--t-end", "5", "--out", "res", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "servo: ok" in p.stdout and "motor.y" in p.stdout
    out = tmp_path / "res"
    assert {f.name for f in out.iterdir()} == {"result.npz", "signals.csv", "summary.json"}
    r = SimulationResult.load(out / "result.npz")
    assert r.t[-1] == pytest.approx(5.0) and "motor.y" in r.signals
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["param_set"] == "aggressive"
    assert summary["overrides"] == {"dist_amp": 0.05, "ref.t_step": 0.5}
    assert summary["t_last"] == pytest.approx(5.0)
    assert summary["signals"]["ref.y"]["max"] == pytest.approx(1.0)
    header = (out / "signals.csv").read_text().splitlines()[0]
    assert header.startswith("t,") and "motor.y" in header


def test_run_default_directory_and_solver(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = main(capsys, "run", str(SUB), "--solver", "rk4", "--dt", "0.01")
    assert code == 0, err
    meta = SimulationResult.load(tmp_path / "out" / "pi_loop" / "result.npz").meta
    assert meta["solver"] == "rk4" and meta["dt"] == 0.01


def test_run_bad_input_exit_2(tmp_path, capsys, monkeypatch):
    p = run("run", str(SERVO), "--out", "o", "--set", "Kq=1", cwd=tmp_path)
    assert p.returncode == 2 and "override 'Kq'" in p.stderr and "Traceback" not in p.stderr
    monkeypatch.chdir(tmp_path)
    for args in (["--set", "Kp"], ["--param-set", "wild"], ["--set", "Kp=[1"],
                 ["--solver", "rk5"], ["--dt", "0"], ["--t-end", "-1"]):
        code, _, err = main(capsys, "run", str(SERVO), "--out", "o", *args)
        assert code == 2, (args, err)
        assert "blocksim: error:" in err
    assert not (tmp_path / "o").exists()


def test_run_failure_exit_1_keeps_good_files(tmp_path):
    out = tmp_path / "o"
    assert run("run", str(SERVO), "--t-end", "2", "--out", "o", cwd=tmp_path).returncode == 0
    good = {n: (out / n).read_bytes() for n in ("result.npz", "signals.csv", "summary.json")}
    (tmp_path / "nan.toml").write_text(NAN)
    p = run("run", "nan.toml", "--out", "o", cwd=tmp_path)
    assert p.returncode == 1
    assert "non-finite value" in p.stderr and "block 'f'" in p.stderr
    assert "RuntimeWarning" not in p.stderr and "Traceback" not in p.stderr
    partial = SimulationResult.load(out / "failed.npz")
    assert partial.meta["status"] == "failed" and 0.9 <= partial.t[-1] < 1.1
    info = json.loads((out / "failed.json").read_text())
    assert info["status"] == "failed" and info["error"]["block"] == "f"
    for n, data in good.items():
        assert (out / n).read_bytes() == data, n
    assert not [f for f in out.iterdir() if f.name.startswith(".")]  # no temporary leftovers


def test_progress_bar(tmp_path):
    p = run("run", str(SERVO), "--t-end", "8", "--progress", "always", "--out", "o",
            cwd=tmp_path)
    assert p.returncode == 0
    assert "%" in p.stderr and "[#" in p.stderr and "t = " in p.stderr


def test_graph(tmp_path, capsys, monkeypatch):
    p = run("graph", str(SUB), "-o", "g.png", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "g.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    monkeypatch.chdir(tmp_path)
    code, _, err = main(capsys, "graph", str(SUB), "-o", "g.svg")
    assert code == 0, err
    svg = (tmp_path / "g.svg").read_text()
    assert "<svg" in svg
    for name in ("plant", "ctrl", "kp", "integ", "Integrator", "lib/pi.toml", "prefilter"):
        assert name in svg, name
    code, _, err = main(capsys, "graph", str(SUB), "-o", "g.dot")
    assert code == 0, err
    dot = (tmp_path / "g.dot").read_text()
    assert dot.startswith('digraph "pi_loop"') and '"cluster_ctrl"' in dot
    assert '"err":"y":e -> "ctrl.@in.e" [label="[0]"]' in dot
    code, _, _ = main(capsys, "graph", str(SUB), "--depth", "0", "-o", "flat.dot")
    assert code == 0 and "cluster" not in (tmp_path / "flat.dot").read_text()
    code, _, _ = main(capsys, "graph", str(SERVO))
    assert code == 0 and (tmp_path / "out" / "servo" / "diagram.png").is_file()
    p = run("graph", str(SERVO), "-o", "g.jpg", cwd=tmp_path)
    assert p.returncode == 2 and "must end in" in p.stderr


def test_linearize(tmp_path, capsys, monkeypatch):
    p = run("linearize", str(SERVO), "--inputs", "sat.u", "--outputs", "motor.y", "err.y",
            "--save", "lin.npz", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    for word in ("A (3 x 3)", "B (3 x 1)", "C (2 x 3)", "D (2 x 1)", "poles", "damping",
                 "natural frequency", "motor.x[0]", "sat.u"):
        assert word in p.stdout, word
    z = np.load(tmp_path / "lin.npz")
    # Loop 0.5 s^2 + s + 4 = 0 (Kp = 4, K = 1, tau = 0.5) and the ISE integrator at 0.
    poles = np.sort_complex(np.linalg.eigvals(z["A"]))
    np.testing.assert_allclose(poles, np.sort_complex(np.array([-1 - 7**0.5 * 1j,
                                                                -1 + 7**0.5 * 1j, 0])),
                               atol=1e-5)
    assert list(z["outputs"]) == ["motor.y", "err.y"]
    assert "0.3536" in p.stdout  # damping of -1 +- j sqrt(7)
    p = run("linearize", str(SERVO), "--outputs", "motr.y", cwd=tmp_path)
    assert p.returncode == 2 and "did you mean 'motor.y'" in p.stderr
    assert "Traceback" not in p.stderr
    monkeypatch.chdir(tmp_path)
    code, out, err = main(capsys, "linearize", str(SUB), "--inputs", "plant.u", "--outputs",
                          "ctrl.u", "--at", "t=2")
    assert code == 0 and "t = 2 s" in out, err
    assert main(capsys, "run", str(SERVO), "--t-end", "3", "--out", "r")[0] == 0
    code, out, err = main(capsys, "linearize", str(SERVO), "--outputs", "motor.y", "--at",
                          "r/result.npz:2.5")
    assert code == 0 and "t = 2.5 s" in out and "B (3 x 0)" in out, err
    # ref.y is an analysis point (a signal perturbed for all its readers); ref.q is nothing.
    for args in (["--inputs", "ref.q", "--outputs", "motor.y"],
                 ["--outputs", "motor.y", "--margins"],
                 ["--loop", "sat.y", "--bode", "out.gif"],
                 ["--outputs", "motor.y", "--at", "yesterday"],
                 ["--outputs", "motor.y", "--at", "r/result.npz:abc"],
                 ["--outputs", "motor.y", "--at", "t=-1"], []):
        code, out, err = main(capsys, "linearize", str(SERVO), *args)
        assert code == 2, (args, out)


def test_types(tmp_path, capsys):
    p = run("types", cwd=tmp_path)
    names = [line.split()[0] for line in p.stdout.splitlines() if line.strip()]
    # Function (a Python callable) cannot come from a file, so it is not listed.
    assert p.returncode == 0 and "Gain" in names and "Function" not in names
    code, out, _ = main(capsys, "types", "Saturation")
    assert code == 0 and "lower" in out
    assert main(capsys, "types", "Saturn")[0] == 2


PLUGIN = '''
import json

def run_levels(spec, out_dir, *, overrides, param_set, t_end, progress):
    """Run at two gains and write one summary."""
    finals = {}
    for kp in (1.0, 3.0):
        r = spec.simulate(param_set, {**overrides, "Kp": kp}, t_end=t_end, progress=progress)
        finals[str(kp)] = float(r["motor.y"][-1])
    (out_dir / "levels.json").write_text(json.dumps(finals))
    return 0 if t_end is None or t_end > 1 else 3

def register(registrar):
    registrar.register_runner("demo.levels", run_levels)
'''


def test_runner_from_plugin(tmp_path):
    plug = tmp_path / "plug"
    plug.mkdir()
    (plug / "demoplug.py").write_text(textwrap.dedent(PLUGIN))
    dist = plug / "demoplug-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: demoplug\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[blocksim.blocks]\ndemo = demoplug:register\n")
    (tmp_path / "job.toml").write_text(SERVO.read_text() + '\n[run]\nrunner = "demo.levels"\n')
    p = run("check", "job.toml", cwd=tmp_path, extra_path=plug)
    assert p.returncode == 0 and "runner demo.levels" in p.stdout, p.stderr
    p = run("run", "job.toml", "--t-end", "2", "--out", "o", cwd=tmp_path, extra_path=plug)
    assert p.returncode == 0, p.stderr
    finals = json.loads((tmp_path / "o" / "levels.json").read_text())
    assert set(finals) == {"1.0", "3.0"} and finals["1.0"] != finals["3.0"]
    p = run("run", "job.toml", "--t-end", "0.5", "--out", "o", cwd=tmp_path, extra_path=plug)
    assert p.returncode == 3  # the runner's exit code is the command's
    # Without the plugin the runner is unknown: exit 2, with the name.
    p = run("run", "job.toml", cwd=tmp_path)
    assert p.returncode == 2 and "unknown runner 'demo.levels'" in p.stderr


def test_no_runner_flag_does_a_single_run(tmp_path, capsys, monkeypatch):
    from blocksim.files import registry

    monkeypatch.chdir(tmp_path)
    calls = []
    monkeypatch.setitem(registry._runners, "test.runner", registry.RunnerEntry(
        "test.runner", lambda *a, **k: calls.append(k) or 0))
    (tmp_path / "job.toml").write_text(SERVO.read_text() + '\n[run]\nrunner = "test.runner"\n')
    code, _, err = main(capsys, "run", "job.toml", "--no-runner", "--t-end", "1", "--out", "s")
    assert code == 0 and (tmp_path / "s" / "result.npz").is_file() and not calls, err
    code, _, err = main(capsys, "run", "job.toml", "--set", "Kp=2", "--t-end", "1", "--out", "s")
    assert code == 0 and calls == [{"overrides": {"Kp": 2}, "param_set": None, "t_end": 1.0,
                                    "progress": calls[0]["progress"]}], err


# -- in-process details ---------------------------------------------------------------------------
def test_write_outputs_is_all_or_nothing(tmp_path):
    (tmp_path / "a.txt").write_text("old a")
    (tmp_path / "b.txt").write_text("old b")

    def fail(p: Path) -> None:
        p.write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_outputs(tmp_path, {"a.txt": lambda p: p.write_text("new a"), "b.txt": fail})
    assert (tmp_path / "a.txt").read_text() == "old a"
    assert (tmp_path / "b.txt").read_text() == "old b"
    assert sorted(f.name for f in tmp_path.iterdir()) == ["a.txt", "b.txt"]


def test_progress_bar_waits_then_draws():
    s = io.StringIO()
    bar = cli.ProgressBar(0.0, 10.0, stream=s, delay=3600.0)
    bar(5.0)
    bar.close()
    assert s.getvalue() == ""
    bar = cli.ProgressBar(0.0, 10.0, stream=s, delay=0.0, width=10)
    bar(5.0)
    bar.close()
    assert "[#####.....]" in s.getvalue() and "50.0%" in s.getvalue()
    assert s.getvalue().endswith("\n")
