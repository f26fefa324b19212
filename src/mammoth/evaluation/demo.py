"""``make demo``: the main job on a fresh machine, no download and no dataset at hand.

It generates the embedded simulator data (12 minutes of DART-perturbed expert driving over 12 worlds, first use
only, cached), trains MAMMOTH with the shortened CPU recipe (conf/scale/demo.yaml: 12-minute budget), drives
it in held-out worlds by day and by night (exploration) and along expert routes (visual-goal navigation)
beside the references (privileged expert, untrained policy of the same architecture, straight-ahead driver)
on the same worlds, and writes the report (intervals in every cell) beside the paper's Table I row. Reruns
reuse everything already finished.
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from pathlib import Path

from mammoth.evaluation.tables import TableSpec, run_table, table_specs


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``mammoth-demo`` / ``make demo`` (``--help`` answers without starting any work)."""
    parser = argparse.ArgumentParser(prog="mammoth-demo", description=__doc__.split("\n\n")[0],
                                     epilog="MAMMOTH_ROOT sets the project root (default: the current folder).")
    parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    root = Path(os.environ.get("MAMMOTH_ROOT", ".")).resolve()
    t0 = time.perf_counter()
    conditions = table_specs()["table1"].conditions  # exploration day + night, navigation by day
    report = run_table("table1", root, "demo", spec=TableSpec(["mammoth"], conditions))
    print(f"\ndemo finished in {(time.perf_counter() - t0) / 60:.1f} min; report: {report}")


if __name__ == "__main__":
    main()
