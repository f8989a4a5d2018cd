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

from perch.sim.ground import GroundTexture, default_ground, make_ground
from perch.sim.render import Renderer, RenderError

__all__ = ["GroundTexture", "RenderError", "Renderer", "default_ground", "make_ground"]
