"""The peers' own virtual environments, created and filled by the benchmark on first use.

``bench/.venv-peers`` holds PathSim, bdsim and python-control (``peers/requirements.txt``);
``bench/.venv-simupy`` holds SimuPy with numpy < 2 (``peers/requirements-simupy.txt``), since
SimuPy's latest release does not import under numpy 2. Both are git-ignored.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

BENCH = Path(__file__).resolve().parent


@dataclass(frozen=True)
class PeerEnv:
    """A virtual environment for some peers, with its pinned requirements."""

    name: str
    path: Path
    requirements: Path

    @property
    def python(self) -> Path:
        return self.path / "bin" / "python"

    def ensure(self, log: Callable[[str], None] = print) -> Path:
        """Create the environment and install the requirements unless that was done; return
        its interpreter. Installs again when the requirements file is newer than the stamp."""
        stamp = self.path / ".installed"
        fresh = stamp.exists() and stamp.stat().st_mtime >= self.requirements.stat().st_mtime
        if self.python.exists() and fresh:
            return self.python
        if not self.python.exists():
            log(f"creating {self.path.relative_to(BENCH.parent)} ...")
            # The base interpreter, not this venv's: the peers must not see blocksim's packages.
            base = getattr(sys, "_base_executable", sys.executable)
            subprocess.run([base, "-m", "venv", str(self.path)], check=True)
        log(f"installing {self.requirements.name} into {self.path.name} ...")
        subprocess.run([str(self.python), "-m", "pip", "install", "--quiet", "-r",
                        str(self.requirements)], check=True)
        stamp.write_text("ok\n")
        return self.python

    def versions(self) -> dict[str, str]:
        """``pip freeze`` of the environment as ``{name: version}`` (empty if absent)."""
        if not self.python.exists():
            return {}
        out = subprocess.run([str(self.python), "-m", "pip", "freeze"], capture_output=True,
                             text=True, check=False).stdout
        pairs = (line.split("==", 1) for line in out.splitlines() if "==" in line)
        return {k.lower(): v for k, v in pairs}


PEERS_ENV = PeerEnv("peers", BENCH / ".venv-peers", BENCH / "peers" / "requirements.txt")
SIMUPY_ENV = PeerEnv("simupy", BENCH / ".venv-simupy",
                     BENCH / "peers" / "requirements-simupy.txt")
