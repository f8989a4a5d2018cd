"""perch: follow a moving ground robot with a multirotor and land on it.

Vision-based relative pose from an ArUco marker pattern, trajectory
generation and PI control in the stabilized frame, after Morales et al.,
"Vision-Based Autonomous Following of a Moving Platform and Landing for an
Unmanned Aerial Vehicle", Sensors 2023. Frames and conventions:
``docs/conventions.md``.
"""

__version__ = "0.1.0"
