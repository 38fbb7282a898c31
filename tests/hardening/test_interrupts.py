"""Interrupts are quiet: a Ctrl-C while the command starts (imports, loading, compiling) is one
line and exit 130, and SIGINT or SIGTERM while a sweep starts its workers prints no
multiprocessing traceback.

The start-up cases are made deterministic by a hook on the import system that sends the
process SIGINT when a given module starts loading; the sweep cases send real signals to the
whole process group (as a terminal's Ctrl-C does) once the sweep says it starts its workers.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(os.name != "posix", reason="needs POSIX signals")

ROOT = Path(__file__).resolve().parents[2]

DIAGRAM = """\
wires = ["clk.y -> f.u", "f.y -> int.u"]

[diagram]
name = "interrupts"

[blocks.clk]
type = "Clock"

[blocks.f]
type = "Expression"
expr = "k*u"
inputs = { u = 1 }
params = { k = 1.0 }

[blocks.int]
type = "Integrator"

[solver]
method = "rk4"
t_end = 0.5
"""

CAMPAIGN = """\
[campaign]
name = "interrupts"
diagram = "d.toml"
chunk_size = 1
t_end = 0.5

[sets.k]
[sets.k.vary]
"f.k" = { grid = [1.0, 2.0, 3.0, 4.0] }

[metrics]
y_end = { fn = "final", signal = "int.y" }
"""

#: Sends this process SIGINT when the module TRAP names starts loading (a Ctrl-C at exactly
#: that moment of the start-up).
TRAP = """\
import os, signal, sys

class Trap:
    def find_spec(self, name, path=None, target=None):
        if name == {module!r}:
            sys.meta_path.remove(self)
            os.kill(os.getpid(), signal.SIGINT)
        return None

sys.meta_path.insert(0, Trap())
"""


def env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    e["BLOCKSIM_FAST"] = "0"
    return e


def run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(args, cwd=cwd, env=env(), capture_output=True, text=True,
                          timeout=120)


def assert_quiet(proc: subprocess.CompletedProcess) -> None:
    assert "Traceback" not in proc.stderr, proc.stderr
    assert "blocksim: interrupted" in proc.stderr, proc.stderr
    # main() returns 130; interrupted before it runs, Python ends by SIGINT (a shell: 130)
    assert proc.returncode in (130, -signal.SIGINT), (proc.returncode, proc.stderr)


@pytest.fixture
def diagram(tmp_path: Path) -> Path:
    p = tmp_path / "d.toml"
    p.write_text(DIAGRAM)
    return p


@pytest.mark.parametrize("module", ["blocksim.cli.main", "blocksim.errors"])
def test_ctrl_c_while_the_console_script_imports_the_cli(tmp_path, diagram, module):
    # The console script as pip writes it, under its own name (the hook applies to it only).
    script = tmp_path / "blocksim"
    script.write_text(TRAP.format(module=module) + textwrap.dedent("""\
        from blocksim.cli import main
        sys.exit(main())
        """))
    assert_quiet(run([sys.executable, str(script), "run", str(diagram), "--out", "o"],
                     tmp_path))
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("module", ["numpy", "blocksim.files", "blocksim.run.simulate"])
def test_ctrl_c_while_main_loads_the_engine(tmp_path, diagram, module):
    # numpy, the file reader and the engine load inside main() (scipy only if a run needs
    # it): exit 130 from there.
    script = tmp_path / "drive.py"
    script.write_text(TRAP.format(module=module) + textwrap.dedent(f"""\
        from blocksim.cli import main
        sys.exit(main(["run", {str(diagram)!r}, "--out", "o"]))
        """))
    proc = run([sys.executable, str(script)], tmp_path)
    assert_quiet(proc)
    assert proc.returncode == 130


@pytest.mark.parametrize("module", ["blocksim.cli", "numpy"])
def test_ctrl_c_while_python_m_blocksim_starts(tmp_path, diagram, module):
    script = tmp_path / "drive.py"
    script.write_text(TRAP.format(module=module) + textwrap.dedent(f"""\
        import runpy
        sys.argv = ["blocksim", "run", {str(diagram)!r}, "--out", "o"]
        runpy.run_module("blocksim", run_name="__main__", alter_sys=True)
        """))
    proc = run([sys.executable, str(script)], tmp_path)
    assert_quiet(proc)
    assert proc.returncode == 130


def test_a_library_program_keeps_its_own_interrupts(tmp_path):
    # Importing blocksim from a program does not change how its Ctrl-C is reported.
    script = tmp_path / "prog.py"
    script.write_text("import blocksim, blocksim.cli\nraise KeyboardInterrupt\n")
    proc = run([sys.executable, str(script)], tmp_path)
    assert "Traceback" in proc.stderr and "blocksim: interrupted" not in proc.stderr


def sweep_interrupted(tmp_path: Path, diagram: Path, sig: int) -> tuple[int, str, str, int]:
    """A sweep with 2 workers, ``sig`` sent to its process group as the workers start."""
    (tmp_path / "c.toml").write_text(CAMPAIGN)
    proc = subprocess.Popen(
        [sys.executable, "-m", "blocksim", "sweep", "c.toml", "--out", "o", "--workers", "2",
         "--no-plots", "--no-fast", "--progress", "never"],
        cwd=tmp_path, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        lines = []
        while time.monotonic() < deadline:  # "output ...: computing 4 (4 cases) on a pool"
            line = proc.stdout.readline()
            lines.append(line)
            if not line or "computing" in line:
                break
        time.sleep(0.15)  # the workers are being spawned and import the engine now
        os.killpg(proc.pid, sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, "".join(lines) + out, err, proc.pid


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_sweep_stopped_while_its_workers_start_is_quiet(tmp_path, diagram, sig):
    code, out, err, group = sweep_interrupted(tmp_path, diagram, sig)
    assert "Traceback" not in err, err
    assert code == 130, (code, out, err)
    assert "interrupted" in out + err
    # No worker of the pool is left running (they were all in the sweep's process group).
    deadline = time.monotonic() + 10
    while True:
        try:
            os.killpg(group, 0)
        except ProcessLookupError:
            break
        assert time.monotonic() < deadline, "workers left running"
        time.sleep(0.1)
