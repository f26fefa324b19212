"""``--help`` of every console script (and of ``train.py``) in a fresh interpreter: exit 0, print the usage, start
no work: no files appear in the working folder or under ``MAMMOTH_ROOT``, and little CPU time is spent."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from .helpers import REPO

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

SCRIPTS = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
#: CPU seconds one --help may spend. Importing torch, Lightning and Hydra is ~5 CPU-s on the 2-core machine;
#: real work (generating data, training, driving a world) costs far more. CPU time, not wall time: on a
#: loaded machine the wall time of a few imports is anything from 5 to 90 s.
CPU_LIMIT_S = 30.0


def _command(name: str) -> list[str]:
    """What the console-script wrapper pip generates does (import, set argv, call), without depending on the
    venv's bin/ having been regenerated since a script was added."""
    if name == "train.py":
        return [sys.executable, str(REPO / "train.py"), "--help"]
    module, func = SCRIPTS[name].split(":")
    code = f"import sys; sys.argv = [{name!r}, '--help']; from {module} import {func}; sys.exit({func}())"
    return [sys.executable, "-c", code]


def _wait(pid: int, deadline: float) -> tuple[int | None, float]:
    """(exit code or None on timeout, CPU seconds of the child) via wait4's resource usage."""
    while True:
        done, status, usage = os.wait4(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status), usage.ru_utime + usage.ru_stime
        if time.monotonic() > deadline:
            os.kill(pid, 9)
            _, _, usage = os.wait4(pid, 0)
            return None, usage.ru_utime + usage.ru_stime
        time.sleep(0.2)


@pytest.mark.slow  # nine fresh interpreters, most of which import torch: ~45 CPU-s together
def test_every_entry_point_answers_help_without_side_effects(tmp_path):
    names = [*sorted(SCRIPTS), "train.py"]
    work, root, logs = tmp_path / "cwd", tmp_path / "root", tmp_path / "logs"
    for d in (work, root, logs):
        d.mkdir()
    env = dict(os.environ, MAMMOTH_ROOT=str(root), WANDB_MODE="disabled", MAMMOTH_PROGRESS="0")
    pids = {}
    for name in names:  # all at once; each child's own CPU time is what is checked
        with open(logs / f"{name}.out", "w") as out, open(logs / f"{name}.err", "w") as err:
            pids[name] = subprocess.Popen(_command(name), cwd=work, env=env, stdout=out, stderr=err).pid
    deadline = time.monotonic() + 900  # wall: 584 s measured while both cores trained at higher priority
    failures, cpu = [], {}
    for name, pid in pids.items():
        code, cpu[name] = _wait(pid, deadline)
        out, err = (logs / f"{name}.out").read_text(), (logs / f"{name}.err").read_text()
        if code != 0:
            failures.append(f"{name}: exit {code} (None: killed at the deadline): {err[-1500:]}")
        elif not ("usage:" in out or "Powered by Hydra" in out):
            failures.append(f"{name}: no usage text in {out[:300]!r}")
        elif cpu[name] > CPU_LIMIT_S:
            failures.append(f"{name}: --help took {cpu[name]:.1f} CPU-s (> {CPU_LIMIT_S}): it started work")
    assert not failures, "\n".join(failures)
    leftovers = sorted(str(p.relative_to(tmp_path)) for d in (work, root) for p in d.rglob("*"))
    assert not leftovers, f"--help created files: {leftovers}"
