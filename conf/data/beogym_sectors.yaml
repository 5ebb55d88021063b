# Splat sectors of a campus session for BeoGym (navlab/envs/beogym/build.py): each sector's
# merged cloud coloured from its images nearest in time (eq. 4.1), voxel-downsampled to at most
# max_gaussians, initialised as 3DGS does, optionally refined against the sector's posed images,
# written as sectors/<i>/splat.ply (INRIA layout, sector frame) and listed in the sequence graph.
#   navlab-data data=campus_sectors data.session=...   (first)
#   navlab-data data=beogym_sectors data.session=... [data.refine.steps=7000
#       data.refine.device=cuda data.refine.backend=gsplat data.refine.downscale=1]
session: ${paths.data_dir}/campus/session
max_gaussians: 200000
voxel_m: 0.05          # smallest voxel side; it grows until at most max_gaussians remain
colour_views: 2        # images per camera, nearest each scan in time, that colour its points
opacity: 0.5           # initial opacity (3DGS: 0.1; an unrefined sector must look right)
sh_degree: 0           # higher bands start at zero
background: [0.0, 0.0, 0.0]
refine:                # photometric L1, Adam, one random image per step
  steps: 0             # 0: write the initialisation (the CPU default)
  device: cpu
  backend: torch       # torch (render_torch_params) or gsplat (CUDA, pip install gsplat)
  downscale: 4         # images shrink this many times
  eval_images: 8       # images that measure the loss before and after
  lr: {means: 1.6e-4, scales: 5.0e-3, quats: 1.0e-3, opacities: 5.0e-2, sh: 2.5e-3}
