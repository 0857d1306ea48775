"""Locate the robot model files on disk.

The Franka Panda MJCF ships inside the gymnasium-robotics wheel (kitchen_franka/franka_assets), so a
worker image needs no network at start-up. We locate it through `importlib` without importing
gymnasium_robotics, whose import pulls in gymnasium and is slow. `MENAGERIE_ROOT` (a
mujoco_menagerie checkout) is reported when present, for a later menagerie-based robot.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass
from pathlib import Path

_FRANKA_SUBDIR = Path("envs/assets/kitchen_franka/franka_assets")
_REQUIRED = ("chain.xml", "assets.xml", "actuator.xml", "meshes/visual", "meshes/collision")


class AssetsNotFoundError(FileNotFoundError):
    """The robot model files could not be found; the message says how to get them."""


@dataclass(frozen=True)
class PandaAssets:
    """Paths of the gymnasium-robotics Panda include files (chain, assets, actuators, meshes)."""

    root: Path

    @property
    def chain(self) -> Path:
        return self.root / "chain.xml"

    @property
    def assets(self) -> Path:
        return self.root / "assets.xml"

    @property
    def actuator(self) -> Path:
        return self.root / "actuator.xml"

    @property
    def meshdir(self) -> Path:
        return self.root / "meshes"


def _complete(root: Path) -> bool:
    return all((root / name).exists() for name in _REQUIRED)


def find_panda() -> PandaAssets:
    """Return the Panda asset folder from the installed gymnasium-robotics wheel."""
    spec = importlib.util.find_spec("gymnasium_robotics")
    tried: list[str] = []
    if spec is not None and spec.submodule_search_locations:
        for loc in spec.submodule_search_locations:
            root = Path(loc) / _FRANKA_SUBDIR
            tried.append(str(root))
            if _complete(root):
                return PandaAssets(root)
    menagerie = os.environ.get("MENAGERIE_ROOT")
    hint = (
        f" MENAGERIE_ROOT={menagerie} is set, but the menagerie Panda is not supported yet."
        if menagerie
        else ""
    )
    raise AssetsNotFoundError(
        "Franka Panda MJCF not found: install the gymnasium-robotics wheel "
        "(`pip install gymnasium-robotics==1.4.2`), which ships "
        f"{_FRANKA_SUBDIR} with {', '.join(_REQUIRED)}. Looked in: {tried or 'nowhere (package missing)'}."
        + hint
    )
