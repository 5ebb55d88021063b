# One logged metric over a sweep's runs (navlab.figures.aggregate): per group (method) the mean
# curve over seeds with a Student-t confidence band (<name>.png, <name>.pdf), the final values
# (<name>.csv, <name>.md: mean, CI half-width, seeds, each seed's value) and report.md, which
# lists every missing or failed run. Written to out= (null: the runs directory).
# Compose: navlab-figure figure=curves runs=outputs/rl/multirun/<time>
#          navlab-figure figure=curves runs=outputs/pretrain/multirun/<time> figure.x=step
#            figure.y=train/loss figure.weights=null
_target_: navlab.figures.aggregate.write_curves_report
_partial_: true
_convert_: all
name: curves
# A run's group: the first of these it sets, as a config key (tags.method, ppo.lr) or a
# config-group choice (objective=vep, encoder=e2e).
group_by: [tags.method, objective, encoder]
# One panel per value of the first of these a run sets, e.g. [tags.task]: a panel per game
# (thesis Fig. 3.3); []: one panel.
panel_by: []
x: frames                  # navlab-rl: frames; navlab-pretrain: step
y: train/episode_reward
weights: train/episodes    # each row's weight in the smoothing; null: one per logged row
window: null               # rows per trailing mean; null: a tenth of the run's rows (quickstart)
metrics_files: [metrics.csv, csv/metrics.csv]   # navlab-rl's, navlab-pretrain's
# The (panel, method, seed) the figure needs; each one without a run is listed. null: no check
# (panels null: the panels found).
methods: null
seeds: null
panels: null
confidence: 0.95
title: null      # null: "<y> vs <x>"
x_label: null
y_label: null
digits: 3        # decimals in the Markdown table
