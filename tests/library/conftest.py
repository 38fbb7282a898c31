"""Library test set-up: a private compile cache for the compiled-path tests unless one is given."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def fast_cache_dir(tmp_path_factory):
    """``$BLOCKSIM_CACHE_DIR`` for the session: a fresh directory (a cold compile, as on CI),
    unless the caller set one (to reuse compiled modules between runs)."""
    given = os.environ.get("BLOCKSIM_CACHE_DIR")
    if given:
        yield given
        return
    path = tmp_path_factory.mktemp("blocksim-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("BLOCKSIM_CACHE_DIR", str(path))
        yield str(path)
