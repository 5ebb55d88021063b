"""BeoGym: navigation in Gaussian-splat reconstructions of the USC campus (thesis ch. 5)."""

from navlab.envs.beogym.env import BeoGymEnv
from navlab.envs.beogym.gaussians import Gaussians, load_ply, save_ply
from navlab.envs.beogym.motion import BodyPose, TerrainMotion, intrinsics
from navlab.envs.beogym.render import BACKENDS, render, render_reference, sh_basis
from navlab.envs.beogym.scene import Scene, SectorData

__all__ = [
    "BACKENDS",
    "BeoGymEnv",
    "BodyPose",
    "Gaussians",
    "Scene",
    "SectorData",
    "TerrainMotion",
    "intrinsics",
    "load_ply",
    "render",
    "render_reference",
    "save_ply",
    "sh_basis",
]
