"""Named presets: JSON files in the repository's ``configs/`` folder, one per env/cost setting
(installed as ``rcpo_jax/configs``, package data of rcpo_jax)."""

from __future__ import annotations

import json
import pathlib
from typing import Any, Dict, List


def _preset_dir() -> pathlib.Path:
    """``rcpo_jax/configs`` where the package is installed (pyproject.toml maps the repository's
    ``configs/`` there), else the checkout's top-level ``configs/``."""
    package = pathlib.Path(__file__).resolve().parents[1]
    installed = package / "configs"
    return installed if installed.is_dir() else package.parent / "configs"


PRESET_DIR = _preset_dir()


def list_presets() -> List[str]:
    """Names of the presets in ``configs/`` (file names without ``.json``)."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.json"))


def load_preset(name_or_path: str) -> Dict[str, Any]:
    """The field values of a preset, by name (``configs/NAME.json``) or by path to a JSON file.

    Raises:
      ValueError listing the available presets if ``name_or_path`` matches none, or naming the
      file if it is not a JSON object.
    """
    path = pathlib.Path(name_or_path)
    if not path.suffix:
        path = PRESET_DIR / f"{name_or_path}.json"
    if not path.is_file():
        raise ValueError(f"preset: {name_or_path!r} not found; available: {list_presets()}")
    try:
        values = json.loads(path.read_text())
    except ValueError as error:
        raise ValueError(f"preset {path}: not valid JSON ({error})") from None
    if not isinstance(values, dict):
        raise ValueError(f"preset {path}: must be a JSON object of config fields, got a {type(values).__name__}")
    values.pop("_comment", None)
    return values
