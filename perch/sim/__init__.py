"""Simulation: the world and every simulated stand-in for what a real flight uses.

World, robot, multirotor, wind (``world``, ``robot``, ``multirotor``, ``wind``), the
camera renderer and its ground textures (``render``, ``ground``) and the simulated
camera source (``source``), the simulated autopilot (``autopilot``), MAVLink
loopback (``mavlink_endpoint``, ``loopback``), an external vehicle such as SITL
(``external``), scenarios and the closed-loop runner (``scenario``, ``runner``), the
simulation loop every mode shares and its parts (``loop``, ``vehicle``, ``clock``,
``pipeline``, ``timeline``, ``records``, ``results``) and the live session the ground
station drives (``live``). Nothing outside ``sim``, ``evaluation`` and the command line
imports this package (``docs/architecture.md``).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from perch.sim.ground import GroundTexture, default_ground, make_ground
    from perch.sim.render import Renderer, RenderError

__all__ = ["GroundTexture", "RenderError", "Renderer", "default_ground", "make_ground"]

#: Where each name of ``__all__`` lives: imported when first asked for, so that a module
#: of the package that needs neither (the output worker, ``perch.sim.output_worker``)
#: does not pay for SciPy's FFT and the renderer.
_HOMES = {"GroundTexture": "perch.sim.ground", "default_ground": "perch.sim.ground",
          "make_ground": "perch.sim.ground", "Renderer": "perch.sim.render",
          "RenderError": "perch.sim.render"}


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'perch.sim' has no attribute {name!r}")
    return getattr(importlib.import_module(home), name)
