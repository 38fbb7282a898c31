"""Data files named by blocks of a diagram file (``file = "aero.csv"`` of a lookup table or a
``FromFile`` source): resolved relative to the file that names them, and kept inside the top
diagram's folder tree unless the command is given ``--allow-path DIR``.

The rule is the one of subsystem files (:mod:`blocksim.files.subsystems`: real paths, the
diagram's ``root`` and ``allow_paths``); :func:`data_files_of` installs it, through
:func:`blocksim.library.datafiles.resolving_with`, while the builder creates one block.
"""

from __future__ import annotations

import os
from contextlib import AbstractContextManager
from pathlib import Path

from blocksim.errors import DiagramError
from blocksim.files.subsystems import AnyDiagramFile, is_inside, real_path
from blocksim.library.datafiles import resolving_with


def data_files_of(f: AnyDiagramFile) -> AbstractContextManager[None]:
    """While it is active, blocks resolve data-file names by the folder rules of diagram
    file ``f`` (its folder, its top diagram's ``root``, its ``allow_paths``)."""

    def resolve(ref: str) -> Path:
        target = f.base_dir / ref
        real = real_path(target)
        if not any(is_inside(real, d) for d in (f.root, *f.allow_paths)):
            raise DiagramError(f"data file {ref!r} is outside the diagram's folder {f.root} "
                               f"(it resolves to {real}); files may not leave the top "
                               "diagram's folder unless the command is given --allow-path DIR "
                               "(allow_paths= in Python)")
        return Path(os.path.normpath(target))

    return resolving_with(resolve)
