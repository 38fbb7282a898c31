"""The shipped 1,032-run campaign on 2 workers, and its results.

``diagrams/campaign_uncertainty.toml`` (32 sign corners and 1,000 uniform draws of the 17
uncertain parameters, the Figure 1 loop over 300 s) is swept with ``blocksim sweep
--workers 2`` semantics (:func:`blocksim.campaign.sweep.sweep`, warm compile cache, a new
output folder), timed as a whole. Its results are then checked:

- a digest of every case's status, metrics, criteria and traces, compared with the digest
  of the last run of this part (``bench/_out/campaign.json``) when that was the same campaign
  (its plan hash): the same digest means bit-identical results;
- the first ``check_cases`` cases run again in this process, one by one
  (:func:`blocksim.campaign.execute.run_chunk`), against the sweep's stored rows, bit for bit.

``python -m bench.parts.campaign_time [WORKERS]`` prints the table and writes the JSON to
``bench/_out/campaign.json`` (the next run's "previous").
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
CAMPAIGN = ROOT / "diagrams" / "campaign_uncertainty.toml"
PREVIOUS = ROOT / "bench" / "_out" / "campaign.json"
#: The issue's target for the whole sweep on 2 workers [s].
TARGET_S = 120.0


def results_digest(data: Any) -> str:
    """sha256 of every case's index, status, metrics, criteria and traces (in case order)."""
    h = hashlib.sha256()
    for a in (data.case, data.status, data.metrics, data.criteria,
              *(data.traces[k] for k in sorted(data.traces))):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def part_campaign(workers: int = 2, check_cases: int = 16,
                  limit: int | None = None) -> dict[str, Any]:
    """Sweep the campaign on ``workers`` processes (its first ``limit`` cases: a smoke test);
    the time and the checks of its results."""
    from blocksim.campaign import load_campaign
    from blocksim.campaign.execute import run_chunk
    from blocksim.campaign.store import CampaignStore
    from blocksim.campaign.sweep import sweep

    out: dict[str, Any] = {"status": "ok", "campaign": str(CAMPAIGN.relative_to(ROOT)),
                           "workers": workers, "load_before": _load()}
    plan = load_campaign(CAMPAIGN).plan()
    out["cases"] = len(plan.cases) if limit is None else min(limit, len(plan.cases))
    out["plan_hash"] = plan.cases_hash
    lines: list[str] = []
    with tempfile.TemporaryDirectory(prefix="blocksim-campaign-") as tmp:
        t0 = time.perf_counter()
        code = sweep(CAMPAIGN, out=Path(tmp) / "out", workers=workers, progress="never",
                     plots=False, limit=limit, echo=lines.append)
        out["wall_s"] = time.perf_counter() - t0
        out["exit_code"] = code  # 1: some case failed a criterion (the report says which)
        data = CampaignStore(Path(tmp) / "out").load(plan, limit)
    out["load_after"] = _load()
    out["runs_per_s"] = len(data) / out["wall_s"]
    out["stored_cases"] = len(data)
    out["digest"] = results_digest(data)
    out["sweep_lines"] = [ln.strip() for text in lines for ln in text.splitlines()
                          if "this sweep" in ln or "compiled plan" in ln]
    prev = _previous()
    if (prev and prev.get("plan_hash") == plan.cases_hash and prev.get("digest")
            and prev.get("cases") == out["cases"]):
        out["same_as_previous"] = prev["digest"] == out["digest"]
        out["previous_finished"] = prev.get("finished")
    again = run_chunk(plan.spec, plan.cases[:check_cases])
    rows = {int(c): i for i, c in enumerate(data.case.tolist())}
    same = all(np.array_equal(cr.metrics, data.metrics[rows[cr.index]], equal_nan=True)
               and np.array_equal(cr.criteria, data.criteria[rows[cr.index]])
               and int(cr.status) == int(data.status[rows[cr.index]]) for cr in again)
    out["recomputed"] = {"cases": len(again), "bit_identical": bool(same)}
    return out


def render(d: dict[str, Any]) -> list[str]:
    """Markdown lines of a :func:`part_campaign` result."""
    ok = "yes" if d["wall_s"] <= TARGET_S else "no"
    lines = [f"`blocksim sweep {d['campaign']} --workers {d['workers']}` (warm compile cache, "
             f"a new output folder): {d['cases']} runs in {d['wall_s']:.1f} s = "
             f"{d['runs_per_s']:.2f} runs/s; target <= {TARGET_S:g} s: {ok}. Load averages "
             f"{d['load_before']} before, {d['load_after']} after.", ""]
    rec = d["recomputed"]
    lines.append(f"- results digest `{d['digest'][:16]}`"
                 + ("" if "same_as_previous" not in d else
                    f"; the last run of this part ({d.get('previous_finished')}): "
                    + ("identical" if d["same_as_previous"] else "DIFFERENT")))
    lines.append(f"- the first {rec['cases']} cases again in one process: "
                 + ("bit-identical" if rec["bit_identical"] else "DIFFERENT"))
    lines += [f"- {ln.strip()}" for ln in d.get("sweep_lines", [])]
    return lines


def _load() -> list[float]:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return []


def _previous() -> dict[str, Any] | None:
    try:
        return json.loads(PREVIOUS.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def main() -> int:
    """Sweep, print, and keep the JSON for the next run's comparison."""
    d = part_campaign(int(sys.argv[1]) if len(sys.argv) > 1 else 2)
    d["finished"] = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    PREVIOUS.parent.mkdir(parents=True, exist_ok=True)
    PREVIOUS.write_text(json.dumps(d, indent=2, default=str) + "\n")
    print("\n".join(render(d)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
