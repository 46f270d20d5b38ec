"""The package's parameter files: where they are (a source checkout or an installed share
directory) and what a node reads from them.

ROS-free, so the CLIs, the bag writer, the evaluation and the tools all read parameter YAML the one
way the nodes do (``node_params``) instead of each walking ``ros__parameters`` by hand.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from minebl_ros.core.errors import MineblError

WILDCARD = "/**"
"""The parameter-file section every node reads."""


class ResourceError(MineblError, ValueError):
    """A named parameter file or scenario that does not exist."""


class ParamFileError(ResourceError):
    """A parameter file that does not exist, is not YAML, or is not a mapping of node sections."""


def read_param_file(path: Path | str) -> dict[str, Any]:
    """The document of a ROS parameter file ({} when empty): the one place parameter YAML is parsed."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ParamFileError(f"parameter file '{path}' does not exist") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ParamFileError(f"parameter file '{path}' is not readable YAML: {' '.join(str(exc).split())}") from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise ParamFileError(f"parameter file '{path}' is not a mapping of node sections")
    return doc


def node_params(files: Sequence[Path | str], node: str = WILDCARD) -> dict[str, Any]:
    """The parameters ``node`` gets from these files: in each file its ``/**`` section, then its own
    (``node`` or ``/node``); later files and sections win. ``node="/**"`` reads the wildcard only."""
    values: dict[str, Any] = {}
    sections = (WILDCARD,) if node == WILDCARD else (WILDCARD, node.lstrip("/"), "/" + node.lstrip("/"))
    for f in files:
        doc = read_param_file(f)
        for section in sections:
            body = doc.get(section)
            params = body.get("ros__parameters") if isinstance(body, dict) else None
            if isinstance(params, dict):
                values.update(params)
    return values


def params_dir() -> Path:
    src = Path(__file__).resolve().parents[1] / "params"
    if src.is_dir():
        return src
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("minebl_ros")) / "params"
    except (ImportError, LookupError) as exc:
        raise ResourceError(f"cannot find the minebl_ros params directory: {exc}") from exc


def scenario_path(name_or_path: str) -> Path:
    """A scenario given by name ('default') or by a path to a YAML file."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise ResourceError(f"scenario file '{p}' does not exist")
        return p
    cand = params_dir() / "scenarios" / f"{name_or_path}.yaml"
    if not cand.is_file():
        known = sorted(x.stem for x in (params_dir() / "scenarios").glob("*.yaml"))
        raise ResourceError(f"unknown scenario '{name_or_path}' (known: {', '.join(known) or 'none'})")
    return cand
