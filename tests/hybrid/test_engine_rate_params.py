"""Sample times are structural: a parameter that is also a discrete block's period
(``Block.rate_params``: ``Ts`` of DiscreteIntegrator, DiscretePID, BandLimitedWhiteNoise,
Sensor) is refused at run time, naming it (the kernel would see the new weight at the old
rate); a diagram parameter ``${Ts}`` in the file changes both."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest

import blocksim as bs
from blocksim import cli
from blocksim.campaign import load_campaign
from blocksim.errors import DiagramError
from blocksim.files import DiagramFile, DiagramFileError
from blocksim.library import BandLimitedWhiteNoise, Constant, DiscreteIntegrator, DiscretePID
from blocksim.run.batch import simulate_batch

DIAGRAM = """\
wires = ["one.y -> acc.u"]

[diagram]
name = "acc"

[parameters]
Ts = 0.1

[blocks.one]
type = "Constant"
value = 1.0

[blocks.acc]
type = "DiscreteIntegrator"
Ts = "${Ts}"

[solver]
method = "rk4"
dt = 0.01
t_end = 1.0
log_dt = 0.05
"""


def accumulator(Ts: float = 0.1) -> bs.Diagram:
    d = bs.Diagram("acc")
    d.add("one", Constant(1.0))
    d.add("acc", DiscreteIntegrator(Ts))
    d.connect("one.y", "acc.u")
    return d


def test_run_time_sample_time_is_refused_naming_it():
    model = accumulator().build()
    with pytest.raises(DiagramError, match=r"'acc\.Ts' is the sample time of block 'acc'.*"
                                           r"diagram file"):
        bs.simulate(model, 1.0, dt=0.01, params={"acc.Ts": 0.2})
    with pytest.raises(DiagramError, match=r"'acc\.Ts' is the sample time"):
        model.set_param("acc.Ts", 0.2)
    with pytest.raises(DiagramError, match=r"'acc\.Ts' is the sample time"):
        simulate_batch(model, 1.0, dt=0.01, params={"acc.Ts": [0.1, 0.2]})
    # the other parameters are still run-time values
    res = bs.simulate(model, 1.0, dt=0.01, params={"acc.gain": 2.0}, fast=False)
    assert res["acc.y"][-1] == pytest.approx(2.0, abs=1e-12)


@pytest.mark.parametrize("block", [DiscretePID(0.1, kp=1.0), BandLimitedWhiteNoise(Ts=0.1)])
def test_every_block_with_a_period_parameter_declares_it(block):
    d = bs.Diagram("one")
    d.add("b", block)
    if "u" in block.input_ports:
        d.add("c", Constant(1.0))
        d.connect("c.y", "b.u")
    model = d.build()
    assert model.layout.rate_params == {"b.Ts"}
    with pytest.raises(DiagramError, match=r"'b\.Ts' is the sample time of block 'b'"):
        model.context({"b.Ts": 0.05})


def test_file_parameter_changes_weight_and_rate(tmp_path, capsys):
    path = tmp_path / "acc.toml"
    path.write_text(DIAGRAM)
    spec = DiagramFile.read(path)
    slow = spec.simulate(overrides={"Ts": 0.2}, fast=False)
    fast = spec.simulate(fast=False)

    def at(res, t: float) -> float:
        return float(res["acc.y"][int(np.argmin(abs(res.t - t)))])

    # y = k Ts held over [k Ts, (k + 1) Ts): the weight and the rate changed together
    assert (at(fast, 0.15), at(slow, 0.15), at(slow, 0.25)) == pytest.approx((0.1, 0.0, 0.2),
                                                                            abs=1e-12)
    assert at(slow, 1.0) == pytest.approx(1.0, abs=1e-12)
    assert model_hits(spec.build(overrides={"Ts": 0.2})) == pytest.approx(0.2)
    code = cli.main(["run", str(path), "--set", "Ts=0.2", "--out", str(tmp_path / "o"),
                     "--no-fast"])
    assert code == 0, capsys.readouterr().err


def model_hits(model) -> float:
    (rate,) = model.plan.rates
    return rate.period


def test_campaign_axis_on_a_sample_time_is_refused_at_its_line(tmp_path):
    (tmp_path / "acc.toml").write_text(DIAGRAM)
    camp = tmp_path / "camp.toml"
    camp.write_text(textwrap.dedent("""\
        [campaign]
        name = "rates"
        diagram = "acc.toml"

        [sets.periods]
        [sets.periods.vary]
        "acc.Ts" = { grid = [0.1, 0.2] }

        [metrics]
        y_end = { fn = "final", signal = "acc.y" }
        """))
    with pytest.raises(DiagramFileError, match=r"'acc\.Ts' is the sample time") as info:
        load_campaign(camp).plan()
    assert "camp.toml" in str(info.value)
