# How well the agent behind each play dataset played (navlab.figures.play_scores): per game of
# each source folder, the raw returns of the episodes that ended, their mean with a 95%
# Student-t interval over episodes, and the range. Written to out= (null: runs) as <name>.md/.csv.
# Compose: navlab-figure figure=play_scores runs=outputs/sweeps/fig3_3
#            'figure.sources=[data/atari_play,data_agent/atari_play]'
_target_: navlab.figures.play_scores.write_play_scores_report
_partial_: true
_convert_: all
name: play_scores
sources: []      # folders of one play dataset per game, relative to runs
confidence: 0.95
digits: 1
