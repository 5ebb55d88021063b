"""The thesis's Atari games and the mapping from Gymnasium names to ALE ROM ids."""

from __future__ import annotations

import ale_py
import gymnasium

# Shoot'em-up games with FIRE in their action set (thesis section 3.4.1).
ATARI_TRAIN_GAMES = ("DemonAttack", "SpaceInvaders")
ATARI_TEST_GAMES = ("Phoenix", "AirRaid", "Carnival", "BeamRider")


def rom_id(game: str) -> str:
    """Returns the ALE ROM id of a game, e.g. ``"space_invaders"`` for ``"SpaceInvaders"``.

    Args:
        game: the game part of a Gymnasium id ``ALE/<game>-v5``.

    Raises:
        ValueError: ``game`` is not an ALE game.
    """
    gymnasium.register_envs(ale_py)
    try:
        spec = gymnasium.spec(f"ALE/{game}-v5")
    except gymnasium.error.Error as e:
        raise ValueError(
            f"game {game!r}: expected an ALE game name like 'SpaceInvaders' "
            f"(Gymnasium id ALE/<game>-v5); {e}"
        ) from None
    return spec.kwargs["game"]
