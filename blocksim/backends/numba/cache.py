"""The disk cache of compiled modules.

numba's ``cache=True`` stores compiled machine code beside a function's source file, keyed by
that file's path and time stamp. So the generated module is written to a real file named by a
hash of everything it depends on (its source, the fingerprint of the kernels it calls, the
numba/numpy/Python versions), and numba's cache files land in ``__pycache__`` next to it. A
changed kernel gives a new name, hence a new compile; an unchanged one finds both files.

The directory is ``$BLOCKSIM_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/blocksim`` or
``~/.cache/blocksim``, with the modules in its ``fast/`` subdirectory. Files are created
atomically (written to a temporary name, then linked into place only if absent), so concurrent
runs never see a partial file and never rewrite one another's, which would change its time
stamp and invalidate numba's cache entries.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import platform
import sys
import tempfile
import threading
import types
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any


def cache_root() -> Path:
    """The cache directory (created on first use by :func:`module_file`)."""
    env = os.environ.get("BLOCKSIM_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "blocksim"


def module_key(source: str, fingerprint: str) -> str:
    """Hash of the generated source, the kernels' fingerprint, the intrinsics' source and
    the toolchain versions."""
    import numba
    import numpy

    from blocksim.backends.numba import intrinsics
    from blocksim.backends.numba.codegen import CODEGEN_VERSION

    # The intrinsics are compiled into the module without appearing in its source.
    helpers = Path(intrinsics.__file__).read_text()
    h = hashlib.sha256()
    for part in (source, fingerprint, helpers, numba.__version__, numpy.__version__,
                 sys.version, platform.machine(), str(CODEGEN_VERSION)):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()


def _writable_dir() -> Path:
    d = cache_root() / "fast"
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".probe-{uuid.uuid4().hex}"
        probe.write_text("")
        probe.unlink()
        return d
    except OSError:
        # A read-only home (some CI runners): compile anyway, cached for this machine's
        # temporary directory only.
        user = os.getuid() if hasattr(os, "getuid") else 0
        d = Path(tempfile.gettempdir()) / f"blocksim-{user}" / "fast"
        d.mkdir(parents=True, exist_ok=True)
        return d


def module_path(key: str) -> Path:
    """Where the module of ``key`` is (or will be) written."""
    return _writable_dir() / f"bs_{key[:32]}.py"


def module_name(key: str) -> str:
    """The name the module of ``key`` is imported under."""
    return f"_blocksim_fast_{key[:32]}"


def is_loaded(key: str) -> bool:
    """Whether the module of ``key`` is already imported in this process."""
    return module_name(key) in sys.modules


def numba_index(path: Path, function: str) -> bool:
    """Whether numba's cache holds an index of ``function`` of the module file ``path``
    (beside it in ``__pycache__``, or under ``$NUMBA_CACHE_DIR`` as numba puts it)."""
    from numba.core import config
    from numba.core.caching import UserProvidedCacheLocator

    if config.CACHE_DIR:
        where = Path(config.CACHE_DIR) / UserProvidedCacheLocator.get_suitable_cache_subpath(
            str(path))
    else:
        where = path.parent / "__pycache__"
    tag = f"py{sys.version_info[0]}{sys.version_info[1]}"
    return any(where.glob(f"{path.stem}.{function}-*.{tag}.nbi"))


def module_file(key: str, source: str) -> Path:
    """The file holding ``source`` under ``key``, written atomically if it is not there yet."""
    path = module_path(key)
    d = path.parent
    if path.exists():
        try:
            if path.read_text() == source:
                return path
        except OSError:
            pass
    tmp = d / f".{path.name}.{os.getpid()}.{uuid.uuid4().hex}.tmp"
    tmp.write_text(source)
    try:
        try:
            os.link(tmp, path)  # atomic, and fails if another run created it meanwhile
        except FileExistsError:
            if path.read_text() != source:  # not ours (cannot happen short of a collision)
                os.replace(tmp, path)
        except OSError:  # no hard links on this file system
            os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def load_module(path: Path, key: str, namespace: Mapping[str, Any]) -> tuple[types.ModuleType,
                                                                            bool]:
    """Import the module at ``path`` with ``namespace`` pre-set; ``(module, reused)``.

    A module of the same key already imported in this process is reused: same key, same
    source and same kernel code, and the parameters are an argument.
    """
    name = module_name(key)
    mod = sys.modules.get(name)
    if mod is not None:
        return mod, True
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import the generated module {path}")
    mod = importlib.util.module_from_spec(spec)
    mod.__dict__.update(namespace)
    # numba pickles a cached function's environment by module name and imports it on load:
    # the module must be findable under its name while it runs, and afterwards.
    sys.modules[name] = mod
    try:
        spec.loader.exec_module(mod)
    except BaseException:
        del sys.modules[name]
        raise
    return mod, False

_shared: dict[str, types.ModuleType] = {}
_shared_lock = threading.Lock()


def shared_module(name: str, source: Callable[[], str]) -> types.ModuleType:
    """A module that depends on no diagram (the shared integration loops, the Radau loop):
    ``source()`` written to the cache directory under the fingerprint ``name`` and imported
    once per process; its functions compile, or load from numba's cache, on first use."""
    mod = _shared.get(name)
    if mod is None:
        with _shared_lock:
            mod = _shared.get(name)
            if mod is None:
                text = source()
                key = module_key(text, name)
                mod, _ = load_module(module_file(key, text), key, {})
                _shared[name] = mod
    return mod

