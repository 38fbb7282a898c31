"""Registration of the ahv_blocks block types (and the main-job runner) for diagram files.

``blocksim`` finds this through the ``blocksim.blocks`` entry point declared in
``pyproject.toml``; :func:`register` can also be called by hand.
"""

from __future__ import annotations

from collections.abc import Callable

from .decoupling import ControlEffect, Decoupling
from .disturbances import ChannelDisturbance, UncertaintySchedule
from .dsc import DSCStage
from .ndo import NDO
from .plant import ChannelLinearization, LumpedDisturbance, Plant
from .td import TD

#: Diagram-file type name -> block class.
BLOCK_TYPES: dict[str, type] = {
    "ahv.Plant": Plant,
    "ahv.ChannelLinearization": ChannelLinearization,
    "ahv.LumpedDisturbance": LumpedDisturbance,
    "ahv.TD": TD,
    "ahv.NDO": NDO,
    "ahv.DSCStage": DSCStage,
    "ahv.Decoupling": Decoupling,
    "ahv.ControlEffect": ControlEffect,
    "ahv.ChannelDisturbance": ChannelDisturbance,
    "ahv.UncertaintySchedule": UncertaintySchedule,
}


def register(register_block_type: Callable[..., None] | None = None) -> None:
    """Register every ahv block type (with ``blocksim.io.registry.register_block_type``)."""
    if register_block_type is None:
        from blocksim.io.registry import register_block_type
    for name, cls in BLOCK_TYPES.items():
        cls.registry_name = name
        register_block_type(name, cls)
