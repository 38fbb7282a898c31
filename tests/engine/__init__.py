"""Tests of the blocksim engine core."""
