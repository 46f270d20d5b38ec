"""Locate the package's parameter files in a source checkout or an installed share directory."""

from __future__ import annotations

from pathlib import Path

from minebl_ros.core.errors import MineblError


class ResourceError(MineblError, ValueError):
    """A named parameter file or scenario that does not exist."""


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
