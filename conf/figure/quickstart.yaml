# The quickstart report (navlab-quickstart's last stage): value probe per encoder and
# frozen-encoder PPO reward vs frames on the held-out game.
_target_: navlab.figures.quickstart.write_report
_partial_: true
encoders: [vep, tcn, random]
rl_game: Phoenix
