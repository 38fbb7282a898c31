"""Part (h) of the suite: the first run's phases table (no timings asserted)."""

from __future__ import annotations

from bench.parts import first_run


def test_render_lists_every_phase_of_both_runs():
    run = {**dict.fromkeys(first_run.PHASES, 1.0), "runs_wall_time": [0.5, 0.25, 0.25],
           "status": 0}
    d = {"status": "ok", "command": "main job", "machine_load": {"cold": [0.1] * 3,
                                                                 "warm": [0.2] * 3},
         "cold": run, "warm": {**run, "total": 2.5}}
    text = "\n".join(first_run.render(d))
    for ph in first_run.PHASES:
        assert f"| {ph} |" in text
    assert "total / sum = 2.50" in text and "sum 1.00 s" in text


def test_the_script_runs_the_main_job_phases_in_order():
    # the script is plain Python text run by a fresh interpreter: compile it here at least
    compile(first_run.SCRIPT, "<first_run.SCRIPT>", "exec")
    order = [first_run.SCRIPT.index(f'"{k}"') for k in ("import", "load", "build", "compile",
                                                        "simulate", "write")]
    assert order == sorted(order)


def test_campaign_part_renders_and_digests():
    import numpy as np

    from bench.parts import campaign_time

    class Data:
        case = np.arange(3)
        status = np.zeros(3, dtype=np.int8)
        metrics = np.ones((3, 2))
        criteria = np.ones((3, 1), dtype=np.int8)
        traces = {"eV": np.zeros((3, 4))}

    d1 = campaign_time.results_digest(Data())
    Data.metrics = np.ones((3, 2)) * 2
    assert campaign_time.results_digest(Data()) != d1
    d = {"campaign": "diagrams/c.toml", "workers": 2, "cases": 3, "wall_s": 60.0,
         "runs_per_s": 0.05, "load_before": [0.1] * 3, "load_after": [0.2] * 3, "digest": d1,
         "same_as_previous": True, "previous_finished": "then",
         "recomputed": {"cases": 2, "bit_identical": True}, "sweep_lines": []}
    text = "\n".join(campaign_time.render(d))
    assert "target <= 120 s: yes" in text and "identical" in text
