"""The package installs without the source tree: a wheel carries the configs and its entry point trains."""

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
from setuptools import find_namespace_packages

from .helpers import REPO

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11


def test_package_list_names_every_package_under_src():
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    found = {p for p in find_namespace_packages(str(REPO / "src"), include=["mammoth*"]) if "egg-info" not in p}
    assert set(cfg["packages"]) == found | {"mammoth.conf"}, "pyproject.toml [tool.setuptools] packages is stale"
    assert cfg["package-dir"]["mammoth.conf"] == "conf"


@pytest.mark.slow
def test_non_editable_install_trains_from_another_folder(tmp_path):
    src = tmp_path / "checkout"  # only what a user's clone has, so nothing else in this tree can leak in
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "local")
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    for name in ("src", "conf"):
        shutil.copytree(REPO / name, src / name, ignore=ignore)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    # The dependencies (torch, lightning, ...) come from this environment instead of being downloaded again.
    Path(site, "deps_from_dev_venv.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    pip = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
                          "--no-build-isolation", "--no-index", str(src)], env=env, capture_output=True, text=True)
    assert pip.returncode == 0, pip.stderr[-3000:]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    probe = subprocess.run([str(py), "-c", "import mammoth, mammoth.resources as r; print(mammoth.__file__); "
                            "print(r.config_dir())"], cwd=elsewhere, env=env, capture_output=True, text=True)
    where, conf = probe.stdout.split()
    assert where.startswith(site) and conf.startswith(site), probe.stdout + probe.stderr
    run = subprocess.run([str(venv / "bin" / "mammoth-train"), "trainer.fast_dev_run=true", "data=synthetic",
                          "trainer.enable_progress_bar=false"], cwd=elsewhere,
                         env=dict(env, OMP_NUM_THREADS="1"), capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    assert list((elsewhere / "outputs" / "mammoth").glob("*/config.yaml")), run.stderr[-2000:]
