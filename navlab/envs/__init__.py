"""Environments and their data builders: ``atari`` (ALE play data), and one subpackage per world.

navlab's own Gymnasium envs register here as ``navlab/<Name>-v0``; their modules load on the
first ``gymnasium.make``.
"""

import gymnasium

gymnasium.register(id="navlab/Catch-v0", entry_point="navlab.envs.catch:CatchEnv")
gymnasium.register(
    id="navlab/StreetLearn-v0", entry_point="navlab.envs.streetlearn.env:StreetLearnEnv"
)
gymnasium.register(id="navlab/PointNav-v0", entry_point="navlab.envs.pointnav.env:PointNavEnv")
gymnasium.register(id="navlab/BeoGym-v0", entry_point="navlab.envs.beogym.env:BeoGymEnv")
