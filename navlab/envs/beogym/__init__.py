"""BeoGym: navigation in Gaussian-splat reconstructions of the USC campus (thesis ch. 5)."""

from navlab.envs.beogym.gaussians import Gaussians, load_ply, save_ply
from navlab.envs.beogym.render import BACKENDS, render, render_reference, sh_basis

__all__ = [
    "BACKENDS",
    "Gaussians",
    "load_ply",
    "render",
    "render_reference",
    "save_ply",
    "sh_basis",
]
