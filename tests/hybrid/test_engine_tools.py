"""The tools on sampled diagrams: ``blocksim check`` names each block's rate, ``blocksim
graph`` colours blocks by rate."""

from __future__ import annotations

from pathlib import Path

import blocksim as bs
from blocksim.cli.check import rate_lines
from blocksim.drawing.dot import to_dot
from blocksim.drawing.layout import COLORS, RATE_COLORS, rate_colors
from blocksim.files import DiagramFile
from blocksim.model.block import Block
from blocksim.model.ports import Port
from blocksim.model.sample import discrete


class Hold(Block):
    def __init__(self, Ts: float, offset: float = 0.0):
        super().__init__(inputs={"u": Port()}, outputs={"y": Port()})
        self.sample_time = discrete(Ts, offset)

    @staticmethod
    def outputs(t, x, u, p):
        return (u[0],)


class Lag(Block):
    def __init__(self):
        super().__init__(inputs={"u": Port()}, outputs={"y": Port(reads=())}, n_states=1)

    @staticmethod
    def outputs(t, x, u, p):
        return (x[0],)

    @staticmethod
    def derivatives(t, x, u, p):
        return (u[0] - x[0],)


def diagram() -> bs.Diagram:
    d = bs.Diagram("rates")
    d.add("plant", Lag())
    d.add("fast", Hold(0.01))
    d.add("slow", Hold(0.05, 0.005))
    d.connect("plant.y", "fast.u")
    d.connect("fast.y", "slow.u")
    d.connect("slow.y", "plant.u")
    return d


def test_check_lists_each_blocks_rate():
    assert rate_lines(diagram().build()) == [
        "  continuous: plant",
        "  discrete (period 0.01 s, offset 0 s): fast",
        "  discrete (period 0.05 s, offset 0.005 s): slow"]
    d = bs.Diagram("cont")
    d.add("plant", Lag())
    d.add("h", Hold(0.1))
    d.blocks.pop("h")
    d.expose_input("u", "plant.u")
    assert rate_lines(d.build()) == []  # a continuous diagram: the summary line only


def test_the_summary_counts_held_outputs_apart_from_states():
    # X holds the plant's state and the engine's copies of the two holds' outputs
    m = diagram().build()
    assert m.n_states == 3
    assert "1 states, 2 held output elements," in m.summary()
    two_rate = DiagramFile.read(Path(__file__).parents[2] / "diagrams" / "examples"
                                / "two_rate.toml").build()
    assert ("3 states (1 continuous, 2 discrete), 3 held output elements,"
            in two_rate.summary())


def test_graph_colours_blocks_by_rate():
    d = diagram()
    assert rate_colors(d) == {(0.01, 0.0): RATE_COLORS[0], (0.05, 0.005): RATE_COLORS[1]}
    dot = to_dot(d)
    line = {n: ln for ln in dot.splitlines() for n in ("plant", "fast", "slow")
            if ln.strip().startswith(f"\"{n}\"") and "fillcolor" in ln}
    assert RATE_COLORS[0] in line["fast"] and RATE_COLORS[1] in line["slow"]
    assert COLORS["stateful"] in line["plant"]


def test_blocks_inside_a_sampled_subsystem_take_its_colour():
    sub = bs.Diagram("sub")
    sub.add("plant", Lag())
    sub.expose_input("u", "plant.u")
    sub.expose_output("y", "plant.y")
    sub.run_at(0.1)
    d = bs.Diagram("outer")
    d.add("s", sub)
    d.add("h", Hold(0.02))
    d.connect("s.y", "h.u")
    d.connect("h.y", "s.u")
    line = next(ln for ln in to_dot(d).splitlines()
                if ln.strip().startswith('"s.plant"') and "fillcolor" in ln)
    assert rate_colors(d)[(0.1, 0.0)] == RATE_COLORS[1] and RATE_COLORS[1] in line
