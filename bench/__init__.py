"""Benchmarks of blocksim (``python bench/run_all.py``; results in ``bench/RESULTS.md``).

A package so that the orchestrator, the peer scripts (run in their own virtual environment)
and the smoke test share one definition of the td-ndo loop (:mod:`bench.tdndo`).
"""
