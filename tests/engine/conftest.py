"""Engine-test set-up: plots are drawn with the non-interactive Agg backend."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # no display on CI machines; must happen before pyplot is imported
