"""Atari (ALE) games: the thesis's game split and a play-data recorder."""

from navlab.envs.atari.agents import AGENTS, RandomAgent, StickyFireAgent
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
    "record_play",
    "rom_id",
]
