"""AHV domain package: the air-breathing hypersonic vehicle model and, later, its blocks.

The pure-numpy model (equations of motion, exact Lie derivatives for output linearisation,
parameter sets and trim) is :mod:`ahv_blocks.model`. Nothing here imports the simulation engine.
"""
