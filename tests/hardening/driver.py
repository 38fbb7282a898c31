"""Run mutated cases through the ``blocksim`` command and classify every outcome.

A command's outcome is **acceptable** when it exits 0, 1 or 2 and

* prints no Python traceback (on stdout or stderr);
* an exit 2 names the file (the mutated file, or another file of the case's tree);
* leaves the sandbox as it was: nothing new in ``cwd/`` but ``out/``, nothing in
  ``outside/`` but the secret, no ``PWNED`` file anywhere, and no message shows the secret.

Anything else is a failure of one of these classes: ``traceback``, ``exit_code`` (another exit
code), ``hang`` (past the timeout), ``unnamed`` (exit 2 without the file's name), ``escape``
(something written or read outside the tree), ``crash`` (in-process: an exception that left
``main``), ``wrong_code`` (an acceptable code, but not the one the case calls for: an empty
file or an unknown ``[run]`` key must be refused with 2, not run).
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import resource
import signal
import subprocess
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from tests.hardening.mutate import REPO, SENTINEL, Case

#: Commands keep to this address space (a reference bomb fails instead of eating the machine).
MEMORY_LIMIT = 4 << 30
ACCEPTABLE = {0: "exit 0", 1: "exit 1", 2: "exit 2"}
FAILURES = ("traceback", "exit_code", "wrong_code", "hang", "unnamed", "escape", "crash")


@dataclass
class Outcome:
    """One command of one case, and its verdict (``ok`` or a failure class)."""

    case: Case
    command: list[str]
    code: int | None
    stdout: str
    stderr: str
    seconds: float
    verdict: str
    reason: str = ""

    @property
    def ok(self) -> bool:
        """Whether the outcome is acceptable."""
        return self.verdict == "ok"

    def report(self) -> str:
        """The case, the command, the verdict and the end of stderr, for a failure message."""
        tail = self.stderr[-1500:]
        return (f"{self.case.describe()[:300]}\n  command: blocksim {' '.join(self.command)}\n"
                f"  verdict: {self.verdict} ({self.reason}); exit {self.code}, "
                f"{self.seconds:.1f} s\n  stderr: {tail}")


def commands(case: Case, path: Path, root: Path, *, t_end: float = 0.05,
             run: bool = True, check: bool = True) -> list[list[str]]:
    """``check`` and ``run`` for a diagram; ``sweep`` (2 cases, in process) for a campaign."""
    if case.kind == "campaign":
        return [["sweep", str(path), "--out", str(root / "out"), "--limit", "2",
                 "--chunk-size", "2", "--workers", "0", "--no-plots", "--progress", "never"]]
    out = [["check", str(path)]] if check else []
    if run:
        cmd = ["run", str(path), "--t-end", f"{t_end:g}", "--progress", "never"]
        if not case.default_out:
            cmd += ["--out", str(root / "out")]
        # The last --t-end given wins: a case's own run arguments override the short horizon.
        out.append(cmd + list(case.run_args))
    return out


def snapshot(root: Path) -> set[str]:
    """The files and folders under ``root`` (relative paths)."""
    return {p.relative_to(root).as_posix() for p in root.rglob("*")}


def classify(case: Case, root: Path, code: int | None, stdout: str, stderr: str,
             timed_out: bool, before: set[str]) -> tuple[str, str]:
    """The verdict of one command: ``("ok", "")`` or ``(failure class, reason)``."""
    if timed_out:
        return "hang", "killed at the timeout"
    if "Traceback (most recent call last)" in stderr + stdout:
        last = [ln for ln in stderr.splitlines() if ln.strip()][-1:] or [""]
        return "traceback", last[0][:200]
    if code not in ACCEPTABLE:
        return "exit_code", f"exit {code}"
    if code not in case.expect:
        return "wrong_code", f"exit {code}, expected {'/'.join(map(str, case.expect))}"
    escaped = _escapes(root, before)
    if escaped:
        return "escape", escaped
    if SENTINEL in stderr + stdout:
        return "escape", "a message shows the content of a file outside the tree"
    if code == 2 and not (_names_a_file(case, stderr) or names_an_argument(stderr)):
        return "unnamed", (stderr.strip().splitlines() or ["(no message)"])[-1][:200]
    return "ok", ""


def _escapes(root: Path, before: set[str]) -> str:
    now = snapshot(root)
    allowed = ("out", "cwd/out")
    bad = [p for p in sorted(now - before)
           if not any(p == a or p.startswith(a + "/") for a in allowed)]
    bad += [p for p in now if p.rsplit("/", 1)[-1] == "PWNED"]
    return ", ".join(sorted(set(bad))[:5])


def _names_a_file(case: Case, stderr: str) -> bool:
    names = {case.target.rsplit("/", 1)[-1]}
    names |= {rel.rsplit("/", 1)[-1] for rel, _ in case.extra_files}
    names |= {rel.rsplit("/", 1)[-1] for rel, _ in case.links}
    names |= {"pi.toml", "example_servo.toml", "example_sub.toml"}
    return any(n and n in stderr for n in names) or ".toml" in stderr


def names_an_argument(stderr: str) -> bool:
    """A refused command-line argument (``--t-end nan``): argparse's usage error names the
    argument, which is where the bad input is (the file may be fine)."""
    return re.search(r"^blocksim \w+: error: argument --[\w-]+", stderr, re.M) is not None


def _limit_memory() -> None:  # pragma: no cover - runs in the child
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))


def run_subprocess(case: Case, root: Path, *, timeout: float = 30.0, t_end: float = 0.05,
                   run: bool = True, check: bool = True, fast: bool | None = None,
                   run_after_refusal: bool = True) -> list[Outcome]:
    """Materialise ``case`` under ``root`` and run its commands in subprocesses.

    ``run_after_refusal=False`` (the stress mode) leaves out ``run`` when ``check`` refused
    the file (a correct exit 2) and the case adds no run arguments: ``run`` loads the file
    through the same loader and checks, so it would only repeat the refusal.
    """
    path = case.materialize(root)
    env = dict(os.environ, PYTHONPATH=str(REPO), COLUMNS="100")
    if fast is not None:
        env["BLOCKSIM_FAST"] = "1" if fast else "0"
    else:
        env.pop("BLOCKSIM_FAST", None)
    outcomes = []
    for cmd in commands(case, path, root, t_end=t_end, run=run, check=check):
        before = snapshot(root)
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "blocksim", *cmd], cwd=root / "cwd",
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                                start_new_session=True, preexec_fn=_limit_memory)
        timed_out = False
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            timed_out = True
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            out, err = proc.communicate()
        stdout, stderr = out.decode("utf-8", "replace"), err.decode("utf-8", "replace")
        verdict, reason = classify(case, root, proc.returncode, stdout, stderr, timed_out,
                                   before)
        outcomes.append(Outcome(case, cmd, None if timed_out else proc.returncode, stdout,
                                stderr, time.perf_counter() - t0, verdict, reason))
        if (not run_after_refusal and cmd[0] == "check" and verdict == "ok"
                and proc.returncode == 2 and not case.run_args):
            break
    return outcomes


class CaseTimeout(BaseException):
    """Raised by the alarm of :func:`run_in_process` (a BaseException: nothing swallows it)."""


def run_in_process(case: Case, root: Path, *, timeout: float = 20.0) -> Outcome:
    """Materialise ``case`` and run ``blocksim check`` on it in this process.

    Saves the interpreter's start-up; ``blocksim.cli.main.main`` runs with its output
    captured. An exception leaving ``main`` is a ``crash``; the alarm (main thread only) turns
    a hang into ``hang``.
    """
    from blocksim.cli.main import main

    path = case.materialize(root)
    cmd = ["check", str(path)]
    if case.kind == "campaign":
        cmd = ["sweep", str(path), "--out", str(root / "out"), "--limit", "1", "--chunk-size",
               "1", "--workers", "0", "--no-plots", "--progress", "never"]
    before = snapshot(root)
    out, err = io.StringIO(), io.StringIO()

    def alarm(signum, frame):
        raise CaseTimeout()

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout)
    t0 = time.perf_counter()
    code: int | None = None
    verdict, reason = "", ""
    limit = sys.getrecursionlimit()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(cmd)
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 2
    except CaseTimeout:
        verdict, reason = "hang", f"past {timeout:g} s in process"
    except BaseException as e:  # noqa: BLE001 - every escape from main is the finding
        verdict = "crash"
        reason = f"{type(e).__name__}: {str(e)[:200]}"
        err.write("".join(traceback.format_exception(e))[-3000:])
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        sys.setrecursionlimit(limit)
    seconds = time.perf_counter() - t0
    if not verdict:
        verdict, reason = classify(case, root, code, out.getvalue(), err.getvalue(), False,
                                   before)
    return Outcome(case, cmd, code, out.getvalue(), err.getvalue(), seconds, verdict, reason)
