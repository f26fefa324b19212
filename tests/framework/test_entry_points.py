"""Every console script answers ``--help`` without starting work."""

import importlib

import pytest

from .helpers import REPO

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

SCRIPTS = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
HYDRA = {"mammoth-train", "mammoth-eval"}  # Hydra answers --help itself before the task function runs


@pytest.mark.parametrize("name", sorted(set(SCRIPTS) - HYDRA))
def test_help_answers_without_work(name, capsys, monkeypatch):
    module, func = SCRIPTS[name].split(":")
    main = getattr(importlib.import_module(module), func)
    monkeypatch.setattr("sys.argv", [name, "--help"])
    with pytest.raises(SystemExit) as done:
        main(["--help"])
    assert done.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_demo_is_an_entry_point():
    assert SCRIPTS["mammoth-demo"] == "mammoth.evaluation.demo:main"
