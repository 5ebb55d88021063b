"""The PPO networks: linear policy and value heads, and the end-to-end baseline's encoder trunk.

The frozen path puts its encoder in the env (``FrozenEncoder``), so the heads read stored
embeddings. The end-to-end baseline (thesis Fig. 3.6) instead puts a trainable encoder in the
policy: ``StackedEncoder`` embeds the env's pixel stack into the same (*batch, k * D) layout,
and policy and value share it as one trunk (RLlib's ``vf_share_layers``).

The policy follows the env's action spec: a ``Categorical`` one gets logits, a bounded
continuous one (a Gymnasium ``Box``, e.g. the BEV world's (throttle, steer), thesis ch. 2) a
Gaussian squashed into the bounds (``TanhGaussianHead``, ``StoredActionTanhNormal``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from hydra.utils import instantiate
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Bounded, TensorSpec
from torchrl.envs import EnvBase
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator

from navlab.encoders import to_float_image


class StackedEncoder(nn.Module):
    """One trainable encoder applied to each of the last ``num_stack`` observations.

    The frozen path embeds each step's observation (c = the encoder's ``in_channels``
    channels: ``c / channels_per_frame`` frames) once and stacks the last k embeddings. Here
    the env stacks k + c / channels_per_frame - 1 frames instead (``frames_needed``, passed
    to ``make_env`` as ``frame_stack``) and observation i, oldest first, is frames
    i .. i + c / channels_per_frame - 1: the pixels the frozen path's env showed k - 1 - i
    steps ago. The output has the frozen path's layout, followed by the ``extra_keys``
    vectors as ``FrozenEncoder`` appends them. One difference: after a reset the env pads
    the stack with zero frames, where ``FrozenEncoder`` repeats the first embedding. The
    encoder stays in train mode while it collects too, so one with batch norm would update its
    statistics there; the baseline's Nature-CNN has none.

    Args:
        encoder_config: a Hydra node building the encoder (``_target_`` and its arguments,
            e.g. ``conf/encoder/nature_cnn.yaml``); the module must expose ``in_channels`` and
            map (N, in_channels, H, W) float in [0, 1] to (N, D). Built randomly initialised.
        num_stack: observations embedded per step (k, ``env.embedding_stack``).
        channels_per_frame: 1 for grey frames, 3 for colour ones.
        extra_keys: observation vectors appended to the embeddings (e.g. ``("odometry",)``);
            ``forward`` takes them after the pixels, in this order.
    """

    def __init__(
        self,
        encoder_config: Mapping[str, Any],
        *,
        num_stack: int,
        channels_per_frame: int = 1,
        extra_keys: Sequence[str] = (),
    ) -> None:
        super().__init__()
        if num_stack < 1:
            raise ValueError(f"StackedEncoder: num_stack must be >= 1, got {num_stack}")
        self.config = {
            "encoder": dict(encoder_config),
            "num_stack": num_stack,
            "channels_per_frame": channels_per_frame,
            "extra_keys": list(extra_keys),
        }
        self.encoder = instantiate(self.config["encoder"], _convert_="all")
        channels = getattr(self.encoder, "in_channels", None)
        if not isinstance(channels, int):
            raise ValueError(
                f"StackedEncoder: encoder {type(self.encoder).__name__} has no int in_channels"
            )
        if channels_per_frame < 1 or channels % channels_per_frame:
            raise ValueError(
                f"StackedEncoder: the encoder's {channels} input channels are not whole frames "
                f"of {channels_per_frame} channels"
            )
        self.num_stack = num_stack
        self.channels_per_frame = channels_per_frame
        self.extra_keys = tuple(extra_keys)
        self.frames_per_obs = channels // channels_per_frame
        self.frames_needed = num_stack + self.frames_per_obs - 1

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> StackedEncoder:
        """Rebuilds the trunk that ``config`` (its :attr:`config`) describes."""
        return cls(
            config["encoder"],
            num_stack=config["num_stack"],
            channels_per_frame=config.get("channels_per_frame", 1),
            extra_keys=config.get("extra_keys", ()),
        )

    def forward(self, pixels: torch.Tensor, *extras: torch.Tensor) -> torch.Tensor:
        """Embeds each observation of the stack and concatenates the embeddings, oldest first.

        Args:
            pixels: (*batch, (k + c' - 1) * channels_per_frame, H, W) uint8 (or float in
                [0, 1]) frames, oldest first, c' = the frames per observation.
            *extras: the ``extra_keys`` vectors, each (*batch, d).

        Returns:
            (*batch, k * D + sum d) float embeddings, then the extras.
        """
        batch, (channels, h, w) = pixels.shape[:-3], pixels.shape[-3:]
        per = self.channels_per_frame
        if channels != self.frames_needed * per:
            raise ValueError(
                f"StackedEncoder: expected {self.frames_needed} stacked frames of {per} "
                f"channel(s) ({self.num_stack} observations of {self.frames_per_obs}), got "
                f"{channels} channels"
            )
        if len(extras) != len(self.extra_keys):
            raise ValueError(
                f"StackedEncoder: expected the extra inputs {list(self.extra_keys)}, got "
                f"{len(extras)}"
            )
        flat = to_float_image(pixels.reshape(-1, channels, h, w))
        c = self.frames_per_obs * per
        windows = torch.stack(
            [flat[:, i * per : i * per + c] for i in range(self.num_stack)], dim=1
        )
        z = self.encoder(windows.reshape(-1, c, h, w)).reshape(*batch, -1)  # (*batch, k * D)
        return torch.cat([z, *(x.to(z.dtype) for x in extras)], dim=-1)


def _encoded(trunk: StackedEncoder, pixels_key: str, out_key: str) -> TensorDictModule:
    return TensorDictModule(trunk, in_keys=[pixels_key, *trunk.extra_keys], out_keys=[out_key])


class StoredActionTanhNormal(TanhNormal):
    """TorchRL's ``TanhNormal`` that scores a sample from the action it returns, as PPO does.

    ``ClipPPOLoss`` rescores each stored action with ``log_prob(action)``, which inverts the
    tanh of the float32 action. ``TanhNormal`` itself scores a fresh sample from its exact
    pre-tanh draw (``rsample_and_log_prob``), which ``ProbabilisticActor`` then stores as
    ``action_log_prob``. Once tanh saturates (a pre-tanh value beyond about 5, where float32
    keeps few digits of 1 - |tanh|) the two differ: with a pre-tanh mean of 6 and std 1, 7% of
    the samples were off by more than 0.1 nats, at 8, 76% (measured, torchrl 0.15), so the PPO
    ratio of an unchanged policy is not 1 and a negative advantage times a huge ratio escapes
    the clip. Without the joint methods ``ProbabilisticActor`` scores the returned action with
    ``log_prob`` too: collection and loss compute one function of one stored action, and the
    ratio of an unchanged policy is exactly 1. (The density of a saturated action is read at
    the clamped preimage, atanh(1 - eps); both sides read it there.)
    """

    rsample_and_log_prob = None  # type: ignore[assignment]
    sample_and_log_prob = None  # type: ignore[assignment]


class TanhGaussianHead(nn.Module):
    """A Gaussian's mean from the features and one learnable log-std per action dimension.

    The log-std does not depend on the state (as in the PPO paper's continuous control and
    CleanRL's ``ppo_continuous_action``); it starts at 0, a pre-tanh std of 1, whose squashed
    actions spread over the bounds. The mean's last linear layer starts with 0.01 times its
    default weights and a zero bias, so the first policy acts about alike in every state,
    centred in the bounds (Andrychowicz et al. 2021, "What matters in on-policy RL", found
    this initialisation among the choices that matter most).

    Args:
        mean: (*batch, F) -> (*batch, d) pre-tanh means, ending in an ``nn.Linear``.
        action_dim: d.
    """

    def __init__(self, mean: nn.Module, action_dim: int) -> None:
        super().__init__()
        self.mean = mean
        self.log_std = nn.Parameter(torch.zeros(action_dim))
        last = mean[-1] if isinstance(mean, nn.Sequential) else mean
        with torch.no_grad():
            last.weight.mul_(0.01)
            last.bias.zero_()

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Maps (*batch, F) features to (*batch, d) pre-tanh means and stds."""
        loc = self.mean(features)
        return loc, self.log_std.exp().expand_as(loc)


def continuous_bounds(
    spec: TensorSpec, batch_dims: int
) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The (d,) low and high bounds of a continuous action spec; None for a discrete one.

    Args:
        spec: the env's ``action`` spec, (*batch, d) for a vector action.
        batch_dims: leading dimensions of ``spec`` that index envs (the env's batch size).

    Raises:
        ValueError: a continuous spec without finite bounds, not one vector per env, or with
            bounds that differ between the envs of the batch.
    """
    if spec.domain != "continuous":
        return None
    name = type(spec).__name__
    if not isinstance(spec, Bounded):
        raise ValueError(
            f"make_heads: a continuous action needs finite bounds (a Bounded spec, e.g. a "
            f"gymnasium Box with finite low/high), got {name}"
        )
    shape = spec.shape[batch_dims:]
    if len(shape) != 1:
        raise ValueError(
            f"make_heads: expected one action vector per env, (*batch, d), got {name} of shape "
            f"{tuple(spec.shape)} with {batch_dims} batch dimension(s)"
        )
    low = spec.space.low.reshape(-1, shape[0]).float()
    high = spec.space.high.reshape(-1, shape[0]).float()
    if not ((low == low[0]).all() and (high == high[0]).all()):
        raise ValueError("make_heads: the action bounds differ between the envs of the batch")
    low, high = low[0], high[0]
    if not (low.isfinite().all() and high.isfinite().all() and (high > low).all()):
        raise ValueError(
            f"make_heads: expected finite action bounds with high > low, got low "
            f"{low.tolist()} and high {high.tolist()}"
        )
    return low, high


def action_space(spec: TensorSpec) -> dict[str, Any]:
    """What a checkpoint records of the action spec its policy was built for.

    ``{"type": "categorical", "n": n}`` or ``{"type": "continuous", "low": [...], "high": [...]}``
    (plain lists, so ``torch.load(..., weights_only=True)`` reads them): the continuous
    policy's squashing depends on the bounds, which are not among its weights.

    Args:
        spec: an ``action`` spec that ``make_heads`` takes: (*batch,) indices or (*batch, d)
            vectors.
    """
    bounds = continuous_bounds(spec, len(spec.shape) - 1)
    if bounds is None:
        return {"type": "categorical", "n": int(spec.space.n)}
    return {"type": "continuous", "low": bounds[0].tolist(), "high": bounds[1].tolist()}


def check_action_space(state: Mapping[str, Any], spec: TensorSpec, source: str) -> None:
    """Raises unless the checkpoint ``state``'s recorded ``"action_space"`` (if any) is ``spec``'s.

    Args:
        state: a ``navlab.rl.ppo.save_checkpoint`` dict.
        spec: the ``action`` spec of the env (or actor) it is loaded for.
        source: names the checkpoint in the error.
    """
    recorded = state.get("action_space")
    current = action_space(spec)
    if recorded is not None and recorded != current:
        raise ValueError(
            f"{source}: the policy was trained for the actions {recorded}; the env has {current}"
        )


def make_heads(
    env: EnvBase,
    in_key: str = "embedding",
    *,
    trunk: StackedEncoder | None = None,
    pixels_key: str = "pixels",
    hidden: int = 0,
    uniform: bool = False,
) -> tuple[ProbabilisticActor, ValueOperator]:
    """One linear policy layer and one linear value layer over ``in_key``.

    With ``hidden`` > 0, each head first maps ``in_key`` through its own fully connected
    layer of ``hidden`` units and a ReLU: the thesis's navigation policy, whose embeddings and
    odometry pass through a fully connected layer before the policy layer (separate for the
    value, as RLlib's default ``vf_share_layers=False`` has it).

    The policy layer's outputs depend on the env's action spec. ``Categorical`` (n actions):
    n logits of a ``torch.distributions.Categorical``. Bounded continuous (a (*batch, d)
    ``Bounded`` spec, a Gymnasium ``Box``): d means of a Gaussian with a state-independent
    learnable std (``TanhGaussianHead``), squashed by tanh and scaled into the bounds
    (``StoredActionTanhNormal``). Squashing rather than a Normal that the env clips keeps
    every action inside the spec with no help from the env, and keeps the log-probabilities
    that PPO compares exact functions of the stored action: a clipped Normal is scored
    correctly only if the unclipped sample is what gets stored, and then the env must clip.
    The deterministic action (evaluation) is the scaled tanh of the mean; the entropy bonus,
    with no closed form after tanh, is ``ClipPPOLoss``'s one-sample Monte-Carlo estimate.

    Args:
        env: the env whose action spec is ``Categorical`` or bounded continuous and whose
            observation spec holds ``in_key`` (*batch, F) or, with a trunk, ``pixels_key``
            (*batch, k + c - 1, H, W).
        in_key: the embedding the heads read.
        trunk: None for the frozen path (``in_key`` is an observation); otherwise the
            trainable encoder that the actor runs first, writing ``in_key`` from
            ``pixels_key``. The value head reads the ``in_key`` the actor wrote, so a loss
            must run the actor before the value head (``ClipPPOLoss`` does); a state value
            on its own needs ``value_network(value, trunk)``.
        pixels_key: the trunk's pixel observation.
        hidden: units of each head's hidden layer; 0 for none.
        uniform: start the policy layer at zero: equal logits, the uniform random policy
            (continuous: the Gaussian of mean 0, squashed, at the initial std).

    Returns:
        (actor writing ``action`` and its ``action_log_prob``, value writing ``state_value``).

    Raises:
        ValueError: ``hidden`` < 0, or a continuous action spec that ``continuous_bounds``
            refuses.
    """
    action = env.full_action_spec["action"]
    bounds = continuous_bounds(action, len(env.batch_size))
    if trunk is None:
        features = env.observation_spec[in_key].shape[-1]
    else:
        spec = env.observation_spec
        frame = spec[pixels_key].shape[-3:]
        extras = [torch.zeros((1, spec[k].shape[-1])) for k in trunk.extra_keys]
        with torch.no_grad():
            features = trunk(torch.zeros((1, *frame), dtype=torch.uint8), *extras).shape[-1]
    if hidden < 0:
        raise ValueError(f"make_heads: hidden must be >= 0, got {hidden}")

    def head(outputs: int, zero: bool = False) -> nn.Module:
        layers = [nn.Linear(features, hidden), nn.ReLU()] if hidden else []
        layers.append(nn.Linear(hidden or features, outputs))
        if zero:
            nn.init.zeros_(layers[-1].weight)
            nn.init.zeros_(layers[-1].bias)
        return layers[0] if len(layers) == 1 else nn.Sequential(*layers)

    if bounds is None:
        params = TensorDictModule(
            head(env.action_spec.space.n, uniform), in_keys=[in_key], out_keys=["logits"]
        )
        distribution: dict[str, Any] = {"distribution_class": torch.distributions.Categorical}
    else:
        low, high = bounds
        params = TensorDictModule(
            TanhGaussianHead(head(low.numel(), uniform), low.numel()),
            in_keys=[in_key],
            out_keys=["loc", "scale"],
        )
        distribution = {
            "distribution_class": StoredActionTanhNormal,
            "distribution_kwargs": {"low": low, "high": high},
        }
    dist_keys = list(params.out_keys)
    if trunk is not None:
        params = TensorDictSequential(_encoded(trunk, pixels_key, in_key), params)
    actor = ProbabilisticActor(
        params, in_keys=dist_keys, spec=action, return_log_prob=True, **distribution
    )
    value = ValueOperator(head(1), in_keys=[in_key])
    return actor, value


def rebuild_actor(
    state: Mapping[str, Any], env: EnvBase, *, source: str = "checkpoint"
) -> ProbabilisticActor:
    """The policy of a loaded ``navlab.rl.ppo.save_checkpoint`` state, for ``env``.

    Rebuilds the end-to-end trunk (``"e2e"``) and the heads (``"in_key"``, ``"head_hidden"``,
    the env's action spec) and loads the ``"policy"`` weights. A checkpoint that records its
    ``"action_space"`` must match the env's; older checkpoints, all Categorical, record
    neither it nor ``"in_key"`` (they read ``embedding``).

    Args:
        state: the checkpoint's dict.
        env: an env like the one the policy trained on (its specs size the heads).
        source: names the checkpoint in errors.

    Raises:
        ValueError: the env's action space is not the recorded one (``check_action_space``).
        RuntimeError: the weights do not fit the heads (``load_state_dict``).
    """
    check_action_space(state, env.full_action_spec["action"], source)
    e2e = state.get("e2e")
    trunk = None if e2e is None else StackedEncoder.from_config(e2e)
    actor, _ = make_heads(
        env,
        state.get("in_key", "embedding"),
        trunk=trunk,
        hidden=int(state.get("head_hidden", 0)),
    )
    actor.load_state_dict(state["policy"])
    return actor


def value_network(
    value: ValueOperator,
    trunk: StackedEncoder | None = None,
    in_key: str = "embedding",
    pixels_key: str = "pixels",
) -> TensorDictModule:
    """The module that computes ``state_value`` from an observation on its own.

    Args:
        value: the value head from ``make_heads``.
        trunk: the trunk given to ``make_heads`` (shared, not copied), or None.
        in_key: the embedding the value head reads.
        pixels_key: the trunk's pixel observation.
    """
    if trunk is None:
        return value
    return TensorDictSequential(_encoded(trunk, pixels_key, in_key), value)
