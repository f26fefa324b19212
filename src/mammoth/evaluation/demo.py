"""``make demo``: the main job on a fresh machine, no download and no dataset at hand.

It generates the embedded simulator data (first use only, cached), trains MAMMOTH at smoke scale, drives it
in a held-out world by day and by night (exploration) and along an expert route (visual-goal navigation),
and writes the report beside the paper's Table I row. Reruns reuse everything already finished.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

from mammoth.evaluation.tables import TableSpec, run_table, table_specs


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    root = Path(os.environ.get("MAMMOTH_ROOT", ".")).resolve()
    t0 = time.perf_counter()
    conditions = table_specs()["table1"].conditions  # exploration day + night, navigation by day
    report = run_table("table1", root, "demo", spec=TableSpec(["mammoth"], conditions))
    print(f"\ndemo finished in {(time.perf_counter() - t0) / 60:.1f} min; report: {report}")


if __name__ == "__main__":
    main()
