"""Every built-in block type is usable from diagram files: the catalogue diagram written to
TOML and read back runs to the same numbers."""

from __future__ import annotations

import numpy as np

import blocksim as bs
from blocksim.files import load_diagram, save_diagram

from .test_agreement import builtin_types, catalogue_diagram


def test_catalogue_diagram_round_trips_through_toml(tmp_path):
    d = catalogue_diagram(tmp_path)
    path = save_diagram(d, tmp_path / "catalogue.toml")
    back = load_diagram(path)
    text = path.read_text()
    for name in builtin_types():
        assert f'type = "{name}"' in text
    kw = {"solver": "rk4", "dt": 1e-3, "log_dt": 0.01, "fast": False}
    a = bs.simulate(d, 0.5, **kw)
    b = bs.simulate(back, 0.5, **kw)
    assert a.signals == b.signals
    for name in a.signals:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
