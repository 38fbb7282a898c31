"""The layout of a compiled model: where every output, state and parameter element lives.

Built once from a flattened diagram. Three flat float64 vectors carry a run: ``Y`` (every
output element of every leaf, leaf by leaf, ports in declaration order), ``X`` (the
continuous states) and ``P`` (the parameters). A leaf's input vector ``u`` is gathered from
``Y`` by its ``gather`` indices. Names (``"block.port"``, ``"block.param"``) map to slices of
these vectors. Nothing here changes after the build.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from blocksim.errors import DiagramError, suggest
from blocksim.model.block import Block
from blocksim.model.flatten import FlatModel
from blocksim.model.selection import parse_selection


@dataclass(frozen=True)
class SignalInfo:
    """Where a logged signal lives in the output buffer ``Y``."""

    index: np.ndarray  # flat indices into Y
    shape: tuple[int, ...]
    unit: str | None = None

    @property
    def size(self) -> int:
        """Number of elements."""
        return int(self.index.size)


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class Layout:
    """Slices of ``Y``, ``X`` and ``P`` per leaf, gather indices and names.

    Attributes:
        leaves: qualified leaf names, in layout order; ``blocks``: the leaf blocks.
        leaf_index: leaf name -> index.
        n_outputs, n_states, n_params: sizes of ``Y``, ``X``, ``P``.
        out_offset: ``(leaf, port)`` -> offset of the port's first element in ``Y``.
        leaf_out, leaf_x, leaf_p: per leaf, its slice of ``Y``, ``X`` and ``P``.
        gather: per leaf, the indices into ``Y`` of its input vector ``u`` (read-only).
        leaf_in: per leaf, input port -> slice of ``u``.
        P0, x0: the blocks' declared parameter values and initial state (read-only).
        signals: ``"block.port"`` (and exposed outputs) -> :class:`SignalInfo`.
        state_slices: stateful leaf name -> slice of ``X``; ``state_names``: one per element.
        n_block_states: the blocks' states (continuous and discrete); ``X`` holds after them
            the held outputs of the discrete leaves (``leaf_held``: per leaf its slice of
            ``X`` or ``None``, also for a discrete leaf evaluated live, ``leaf_live``;
            ``held_mask``, ``discrete_mask``: which elements of ``X`` are held outputs,
            which states of discrete or sampled leaves).
        param_slices: ``"block.param"`` -> (slice of ``P``, shape).
        inputs: exposed input name -> leaf index of its Inport.
    """

    def __init__(self, flat: FlatModel):
        self.blocks: tuple[Block, ...] = tuple(leaf.block for leaf in flat.leaves)
        self.leaves: tuple[str, ...] = tuple(leaf.name for leaf in flat.leaves)
        #: per leaf: the rate it runs at (its block's, or its sampled subsystem's), the
        #: fixed-step method of a continuous leaf run at a sample time (else ""), and the
        #: name of that sampled group
        self.leaf_rate = tuple(leaf.rate for leaf in flat.leaves)
        self.leaf_method = tuple(leaf.method for leaf in flat.leaves)
        self.leaf_group = tuple(leaf.group for leaf in flat.leaves)
        self.leaf_index = {n: i for i, n in enumerate(self.leaves)}
        self.out_offset: dict[tuple[int, str], int] = {}
        leaf_out: list[slice] = []
        k = 0
        for li, blk in enumerate(self.blocks):
            start = k
            for p, port in blk.output_ports.items():
                self.out_offset[(li, p)] = k
                k += port.size
            leaf_out.append(slice(start, k))
        self.n_outputs = k
        self.leaf_out = tuple(leaf_out)
        leaf_x: list[slice] = []
        k = 0
        for blk in self.blocks:
            leaf_x.append(slice(k, k + blk.n_states))
            k += blk.n_states
        self.n_block_states = k
        self.leaf_x = tuple(leaf_x)
        # Held outputs of the discrete leaves: engine-owned storage after every block's
        # states (the blocks' own slices stay as they are).
        #: per leaf: a discrete block whose outputs do not hold between hits
        #: (``Block.holds_outputs = False``): evaluated live at every time, no held storage
        self.leaf_live = tuple(
            self.leaf_rate[li].is_discrete and not self.leaf_method[li]
            and not getattr(b, "holds_outputs", True) for li, b in enumerate(self.blocks))
        leaf_held: list[slice | None] = []
        for li in range(len(self.blocks)):
            if self.leaf_rate[li].is_discrete and not self.leaf_live[li] \
                    and self.leaf_out[li].stop > self.leaf_out[li].start:
                n = self.leaf_out[li].stop - self.leaf_out[li].start
                leaf_held.append(slice(k, k + n))
                k += n
            else:
                leaf_held.append(None)
        self.leaf_held = tuple(leaf_held)
        self.n_states = k
        leaf_p: list[slice] = []
        pv = []
        k = 0
        for blk in self.blocks:
            v = blk.param_vector()
            pv.append(v)
            leaf_p.append(slice(k, k + v.size))
            k += v.size
        self.n_params = k
        self.leaf_p = tuple(leaf_p)
        self.P0 = _frozen(np.concatenate(pv) if pv else np.zeros(0))
        self.x0 = _frozen(np.concatenate([*(b.x0 for b in self.blocks),
                                          np.zeros(self.n_states - self.n_block_states)])
                          if self.blocks else np.zeros(0))

        gather: list[np.ndarray] = []
        leaf_in: list[dict[str, slice]] = []
        for li, blk in enumerate(self.blocks):
            idx: list[int] = []
            slices = {}
            for p in blk.input_ports:
                start = len(idx)
                idx.extend(self.out_offset[(s[0], s[1])] + s[2] for s in flat.drivers[(li, p)])
                slices[p] = slice(start, len(idx))
            gather.append(_frozen(np.array(idx, dtype=np.intp)))
            leaf_in.append(slices)
        self.gather = tuple(gather)
        self.leaf_in = tuple(leaf_in)

        self.signals: dict[str, SignalInfo] = {}
        for li, blk in enumerate(self.blocks):
            for p, port in blk.output_ports.items():
                o = self.out_offset[(li, p)]
                self.signals[f"{self.leaves[li]}.{p}"] = SignalInfo(
                    _frozen(np.arange(o, o + port.size)), port.shape, port.unit)
        # Top-level exposed outputs, then subsystem outputs ("ctrl.u"): aliases of leaf outputs.
        for oname, (srcs, port) in [*flat.outputs.items(), *flat.sub_outputs.items()]:
            idx_a = np.array([self.out_offset[(s[0], s[1])] + s[2] for s in srcs],
                             dtype=np.intp)
            if oname not in self.signals:
                self.signals[oname] = SignalInfo(_frozen(idx_a), port.shape, port.unit)
        self.state_slices = {self.leaves[li]: self.leaf_x[li]
                             for li, b in enumerate(self.blocks) if b.n_states}
        self.state_names = [f"{self.leaves[li]}.{s}" for li, b in enumerate(self.blocks)
                            for s in b.state_names]
        for li, held in enumerate(self.leaf_held):
            if held is not None:
                blk = self.blocks[li]
                for p, port in blk.output_ports.items():
                    names = [p] if port.size == 1 else [f"{p}[{j}]" for j in range(port.size)]
                    self.state_names += [f"{self.leaves[li]}.{n}(held)" for n in names]
        #: True for the held-output elements of X (not states of any block)
        self.held_mask = _frozen(np.arange(self.n_states) >= self.n_block_states)
        #: True for the discrete blocks' states
        disc = np.zeros(self.n_states, dtype=bool)
        for li in range(len(self.blocks)):
            if self.leaf_rate[li].is_discrete:
                disc[self.leaf_x[li]] = True
        self.discrete_mask = _frozen(disc)
        #: The continuous states (neither discrete nor held), what the adaptive solvers
        #: integrate and measure (blocksim.run.partial); None when that is every state or
        #: none (the solvers then get the whole state, as for a purely continuous diagram)
        cont = np.flatnonzero(~(disc | self.held_mask))
        self.continuous_index = (_frozen(cont) if 0 < cont.size < self.n_states else None)
        self.param_slices: dict[str, tuple[slice, tuple[int, ...]]] = {}
        for li, blk in enumerate(self.blocks):
            base = self.leaf_p[li].start
            for pname, (sl, shape) in blk.param_slices().items():
                self.param_slices[f"{self.leaves[li]}.{pname}"] = (
                    slice(base + sl.start, base + sl.stop), shape)
        #: ``"block.param"`` names that are also a discrete block's period (Block.rate_params)
        self.rate_params = frozenset(
            f"{self.leaves[li]}.{pname}" for li, blk in enumerate(self.blocks)
            if self.leaf_rate[li].is_discrete for pname in blk.rate_params)
        self.inputs = dict(flat.inputs)
        #: leaves with continuous states, in layout order
        self.stateful = tuple(li for li, b in enumerate(self.blocks) if b.n_states)

    def signal(self, name: str, where: str = "diagram") -> SignalInfo:
        """The signal ``block.port`` (or an exposed output), with an optional element
        selection (``"plant.x[4]"``, ``"plant.x[0:2]"``); unknown names raise, naming
        ``where`` and the nearest known names."""
        base, sel = name, None
        if name.endswith("]") and "[" in name:
            base, _, rest = name.partition("[")
            sel = rest[:-1]
        if base not in self.signals:
            raise DiagramError(f"{where}: unknown signal {base!r}" + suggest(base, self.signals))
        info = self.signals[base]
        if sel is None:
            return info
        idx = parse_selection(sel, info.size, f"signal {name!r}")
        shape = (len(idx),) if len(idx) > 1 else ()
        return SignalInfo(info.index[list(idx)], shape, info.unit)


__all__ = ["Layout", "SignalInfo"]
