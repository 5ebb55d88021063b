# Thesis Fig. 5.1: BeoGym's rendering speed against other simulators, frames per second of a
# single-thread process at 1280 x 720 (episodes of ~200 steps in the thesis). Two benchmarks
# (python -m benchmarks.run, from the repository root): beogym_env drives the synthetic campus
# scene and measures the 1280 x 720 frame rate of each sector (fig_5_1_fps_1280x720), and
# beogym_render the 84 x 84 splat frame rate for 10k, 100k and 1M Gaussians beside the
# thesis's 392 GPU FPS (3DGS after 7,000 iterations). They write beogym_env.json and
# beogym_render.json under ${out}/bench, and draw no figure: the other simulators' FPS are the
# thesis's.
# Both scales are the same: the benchmarks' sizes are the thesis's frame size and one thread
# (the CPU backend; the thesis's renderer ran on a GPU). One job: 69 s here (2026-12-15).
#   navlab-sweep fig5_1
figure: fig5_1
out: outputs/sweeps/${figure}
scale: cpu
stages:
  bench:
    command: python
    overrides: [-m, benchmarks.run, beogym_render, beogym_env, --out, "${out}/bench"]
scales:
  cpu: {}
  thesis: {}
