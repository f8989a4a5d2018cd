"""Simulation: the camera renderer and its ground textures (more to come)."""

from perch.sim.ground import GroundTexture, default_ground, make_ground
from perch.sim.render import Renderer, RenderError

__all__ = ["GroundTexture", "RenderError", "Renderer", "default_ground", "make_ground"]
