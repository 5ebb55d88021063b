# Tables of one number per run (navlab.figures.tables): per value a table, a row per group
# (method) and a column per panel (split, town), each cell the mean ± Student-t CI half-width
# over seeds and n (<name>_<value>.csv, .md; with plot, a bar chart .png, .pdf), and report.md,
# which lists every missing or failed run and every run lacking a value. Written to out= (null:
# the runs directory).
# Compose: navlab-figure figure=tables runs=outputs/sweeps/fig2_8/plan figure.file=metrics.json
#            figure.values=[success_rate,collision_rate]
#          navlab-figure figure=tables runs=outputs/sweeps/fig2_5/eval 'figure.file=classes_*.json'
#            figure.values=[anchor_accuracy.mean] 'figure.panel_by=[tags.task]'
_target_: navlab.figures.tables.write_tables_report
_partial_: true
_convert_: all
name: tables
# The run's JSON, relative to its directory; a glob pattern must match one file per run.
# navlab-plan: metrics.json; navlab-eval: classes_<split>.json, sequences_<split>.json.
file: metrics.json
# Dotted paths into the JSON, a table each: success_rate, anchor_accuracy.mean,
# reconstruction.per_class.straight.iou; an integer indexes a list; key:value over a list is the
# mean over its elements whose key is value (rows.mode:tsc.mean.acc).
values: [success_rate]
# A run's group: the first of these it sets, as a config key or a config-group choice.
group_by: [tags.method, objective, encoder]
# One column per value of the first of these a run sets, e.g. [tags.task]; []: one column.
panel_by: []
# The (panel, method, seed) the tables need; each one without a run is listed. null: no check
# (panels null: the panels found).
methods: null
seeds: null
panels: null
confidence: 0.95
plot: true       # a bar chart per value (mean, CI error bars per group)
title: null      # null: "<file>: <values>"
digits: 3        # decimals in the Markdown tables
