"""The build-time check of rate transitions: each one is driven at the rate it declares."""

from __future__ import annotations

from blocksim.errors import DiagramError
from blocksim.library.discrete import RateTransition
from blocksim.model.flatten import FlatModel


def check_rate_transitions(flat: FlatModel, where: str = "") -> None:
    """Refuse a :class:`RateTransition` whose input is driven directly by a discrete leaf
    (a discrete block, or a leaf of a sampled subsystem) of another rate than its declared
    ``Ts_in``/``offset_in``.

    A continuous or constant driver is accepted: the transition samples it (a zero-order
    hold). Only the direct drivers are checked: a continuous block between a discrete block
    and the transition passes the discrete signal on unchecked.

    Raises:
        DiagramError: naming ``where`` (the diagram), the transition, its declared input rate,
            the driving leaf and that leaf's rate.
    """
    for li, leaf in enumerate(flat.leaves):
        block = leaf.block
        if not isinstance(block, RateTransition):
            continue
        want = block.input_rate
        for src_leaf, port, _ in flat.drivers.get((li, "u"), ()):
            src = flat.leaves[src_leaf]
            rate = src.rate
            if rate.is_discrete and (rate.period, rate.offset) != (want.period, want.offset):
                prefix = f"{where}: " if where else ""
                raise DiagramError(
                    f"{prefix}block '{leaf.name}' (RateTransition) declares its input at "
                    f"{want.describe()}, but '{src.name}.{port}' drives it at "
                    f"{rate.describe()}; set Ts_in/offset_in to the driver's rate")
