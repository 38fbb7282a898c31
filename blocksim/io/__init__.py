"""Diagram files: the block-type registry, the TOML loader and writer.

* :mod:`blocksim.io.registry` — block types and scenario runners by name
  (:func:`register_block_type`, :func:`register_runner`, entry-point group ``blocksim.blocks``);
* :mod:`blocksim.io.load` — :func:`load_diagram`, :class:`DiagramFile` (solver settings,
  parameter sets, logging, layout, run table);
* :mod:`blocksim.io.write` — :func:`save_diagram`, :func:`dumps_diagram`.

The file format is documented in ``docs/diagram-format.md``.
"""

from .errors import DiagramFileError
from .load import (
    DiagramFile,
    SolverSettings,
    load_diagram,
    load_file,
    loads_diagram,
    parse_assignment,
    parse_value,
)
from .registry import (
    BlockType,
    block_types,
    get_block_type,
    get_runner,
    plugin_errors,
    register_block_type,
    register_runner,
    runners,
)
from .write import dumps_diagram, save_diagram

__all__ = [
    "BlockType", "DiagramFile", "DiagramFileError", "SolverSettings", "block_types",
    "dumps_diagram", "get_block_type", "get_runner", "load_diagram", "load_file",
    "loads_diagram", "parse_assignment", "parse_value", "plugin_errors", "register_block_type",
    "register_runner", "runners", "save_diagram",
]
