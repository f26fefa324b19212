"""Where the bundled configs live, for a source checkout and for an installed (non-editable) package alike.

The repository keeps its configs in the top-level ``conf/``; ``pyproject.toml`` maps that folder into the
wheel as the data package ``mammoth.conf`` (``package-dir``), so an installed ``mammoth`` carries them. This
module finds the installed copy through the import system and falls back to the checkout's ``conf/`` (an
editable install that predates the mapping, or ``PYTHONPATH=src``).
"""

from __future__ import annotations

import importlib.util
from functools import lru_cache
from pathlib import Path


@lru_cache(maxsize=1)
def config_dir() -> Path:
    """The ``conf`` folder (training, evaluation, simulator, navigation and data configs)."""
    try:
        spec = importlib.util.find_spec("mammoth.conf")
    except ModuleNotFoundError:  # pragma: no cover - mammoth itself is importable, we are in it
        spec = None
    for location in (spec.submodule_search_locations or []) if spec else []:
        if (Path(location) / "config.yaml").is_file():
            return Path(location)
    checkout = Path(__file__).resolve().parents[2] / "conf"  # src/mammoth/resources.py -> <repo>/conf
    if (checkout / "config.yaml").is_file():
        return checkout
    raise FileNotFoundError(f"mammoth's configs were not found: no installed mammoth.conf package and no {checkout} "
                            "(reinstall the package: pip install .)")
