"""Atari (ALE) games: the thesis's game split, a play-data recorder and a DQN-Replay importer."""

from navlab.envs.atari.agents import AGENTS, RandomAgent, StickyFireAgent
from navlab.envs.atari.dqn_replay import import_dqn_replay
from navlab.envs.atari.games import ATARI_TEST_GAMES, ATARI_TRAIN_GAMES, rom_id
from navlab.envs.atari.record import COLUMNS, FRAME_SHAPE, PREPROCESSING, record_play

__all__ = [
    "AGENTS",
    "ATARI_TEST_GAMES",
    "ATARI_TRAIN_GAMES",
    "COLUMNS",
    "FRAME_SHAPE",
    "PREPROCESSING",
    "RandomAgent",
    "StickyFireAgent",
    "import_dqn_replay",
    "record_play",
    "rom_id",
]
