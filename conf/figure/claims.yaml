# The claims table (navlab.figures.claims): each thesis claim in its own words, the paired
# difference (or ratio) it rests on per panel with its 95% interval over seeds, and a verdict:
# reproduced / contradicted / inconclusive. Written to out= (null: the runs directory) as
# <name>.md and <name>.csv. The sweeps (sweeps/fig3_3.yaml) list their claims.
# Compose: navlab-figure figure=claims runs=outputs/sweeps/fig3_3 out=outputs/sweeps/fig3_3/claims
#            'figure.claims=[{claim: "VEP beats TCN", source: rl, metric: auc, method: vep,
#             baselines: [tcn], panel_by: [tags.task], panels: [Phoenix]}]'
_target_: navlab.figures.claims.write_claims_report
_partial_: true
_convert_: all
name: claims
# Each claim: claim (the thesis's words), source (the runs' subdirectory: rl, pretrain),
# metric (auc | final | a dotted JSON path with {panel}, e.g. outputs.probe.{panel}.r2, with
# file: manifest.json), method, baselines, panels, panel_by ([tags.task] for RL runs; [] for
# a JSON value per panel), kind (beats | ratio, with ratio: 2.0), y, weights (RL metrics).
claims: []
group_by: [tags.method, objective, encoder]
confidence: 0.95
title: null      # null: "Claims"
digits: 3
