"""Robustness of a frozen perception model at deployment (thesis section 2.2.2, Fig. 2.4).

Anchor State Checking (ASC, eq. 2.7) replaces an embedding by its nearest anchor, the
embedding of a labelled in-domain frame, so that the memory model and the policy only see the
training distribution. Temporal State Checking (TSC, eq. 2.8) keeps an embedding only when it
agrees with the memory model's prediction (confidence tau >= rho) and otherwise uses the
prediction; it also stands in for frames that have not arrived (camera 15 Hz, control 50 Hz).

``AnchorStateCheck`` and ``TemporalStateCheck`` are plain modules on (B, D) tensors;
``RobustnessTransform`` applies them in a TorchRL env after ``FrozenEncoder``, and
``make_robustness`` builds it from artifact paths (conf/robustness/*.yaml).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import ArrayLike
from tensordict import TensorDictBase
from torch import nn
from torchrl.data import Binary, Composite
from torchrl.envs import Compose, EnvBase, Transform, TransformedEnv

from navlab.encoders import MDNRNN, load_encoder, save_encoder
from navlab.probes import embed_frames
from navlab.rl.frozen_encoder import FrozenEncoder
from navlab.storage import FrameDataset

METRICS = ("l2", "cosine")
CONFIDENCES = ("cosine", "mse")
MODES = ("none", "asc", "tsc", "asc_tsc")
USED_KEY = "tsc_used_observation"


def _check_choice(name: str, value: str, choices: Sequence[str]) -> str:
    if value not in choices:
        raise ValueError(f"{name}: expected one of {list(choices)}, got {value!r}")
    return value


def _check_latents(name: str, z: torch.Tensor, dim: int) -> None:
    if z.ndim != 2 or z.shape[1] != dim:
        raise ValueError(f"{name}: expected shape (B, {dim}), got {tuple(z.shape)}")


class AnchorStateCheck(nn.Module):
    """Eq. 2.7: an embedding becomes its nearest anchor, ``z_bar = argmin_s ||z - s||``.

    The anchors and their labels are buffers, so the module is stored and rebuilt as an
    encoder artifact from its plain constructor arguments (``save_anchors``, ``load_anchors``);
    build one from embeddings with ``from_anchors`` or from a labelled dataset with
    ``build_anchors``.

    Args:
        num_anchors: N, the number of anchors (the thesis uses 1439).
        dim: D, the embedding size.
        metric: ``"l2"`` (eq. 2.7: least Euclidean distance) or ``"cosine"`` (greatest cosine
            similarity, as upstream).
    """

    def __init__(self, num_anchors: int, dim: int, *, metric: str = "l2") -> None:
        super().__init__()
        if num_anchors < 1 or dim < 1:
            raise ValueError(
                f"AnchorStateCheck: num_anchors and dim must be >= 1, got {num_anchors}, {dim}"
            )
        self.num_anchors, self.dim = num_anchors, dim
        self.metric = _check_choice("AnchorStateCheck.metric", metric, METRICS)
        self.register_buffer("anchors", torch.zeros(num_anchors, dim))
        # -1: no label.
        self.register_buffer("labels", torch.full((num_anchors,), -1, dtype=torch.int64))

    @classmethod
    def from_anchors(
        cls,
        anchors: torch.Tensor,  # (N, D)
        labels: torch.Tensor | None = None,  # (N,)
        *,
        metric: str = "l2",
    ) -> AnchorStateCheck:
        """Builds the check around given anchor embeddings.

        Args:
            anchors: (N, D) anchor embeddings.
            labels: (N,) integer class of each anchor, or None.
            metric: ``"l2"`` or ``"cosine"``.

        Returns:
            The module, in eval mode.
        """
        anchors = torch.as_tensor(anchors)
        if anchors.ndim != 2 or len(anchors) == 0:
            raise ValueError(
                f"anchors: expected shape (N, D) with N >= 1, got {tuple(anchors.shape)}"
            )
        check = cls(*anchors.shape, metric=metric)
        check.anchors.copy_(anchors)
        if labels is not None:
            labels = torch.as_tensor(labels)
            if labels.shape != (len(anchors),):
                raise ValueError(
                    f"labels: expected shape ({len(anchors)},), got {tuple(labels.shape)}"
                )
            check.labels.copy_(labels)
        return check.eval()

    def config(self) -> dict[str, Any]:
        """The artifact config that rebuilds this module (the metric is chosen when loading)."""
        return {
            "_target_": f"{type(self).__module__}.{type(self).__qualname__}",
            "num_anchors": self.num_anchors,
            "dim": self.dim,
        }

    def forward(
        self,
        z: torch.Tensor,  # (B, D)
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Finds each embedding's nearest anchor.

        Args:
            z: (B, D) embeddings.

        Returns:
            ``(z_bar, index, score)``: (B, D) the nearest anchors, (B,) their indices, and
            (B,) the Euclidean distance (``l2``) or cosine similarity (``cosine``) to them.
        """
        _check_latents("AnchorStateCheck: z", z, self.dim)
        z = z.to(self.anchors)
        if self.metric == "l2":
            # The direct difference, not the matrix-product expansion, so ties and
            # near-ties are decided as a brute-force search would decide them.
            distance = torch.cdist(z, self.anchors, compute_mode="donot_use_mm_for_euclid_dist")
            score, index = distance.min(dim=1)
        else:
            similarity = F.normalize(z, dim=1) @ F.normalize(self.anchors, dim=1).T
            score, index = similarity.max(dim=1)
        return self.anchors[index], index, score


def build_anchors(
    encoder: nn.Module,
    dataset: FrameDataset,
    indices: ArrayLike,
    *,
    labels_column: str | None = "road_class",
    per_class: int | None = None,
    seed: int = 0,
    metric: str = "l2",
    batch_size: int = 256,
) -> AnchorStateCheck:
    """Embeds labelled frames of ``dataset`` as ASC anchors.

    Args:
        encoder: the frozen perception encoder, (B, C, H, W) float in [0, 1] -> (B, D).
        dataset: the labelled frames (e.g. an fpv_bev split).
        indices: (M,) frame indices to draw the anchors from.
        labels_column: the per-frame integer class column, or None for unlabelled anchors.
        per_class: keep at most this many frames of each class, drawn by ``seed``; None keeps
            every index.
        seed: seeds the per-class draw.
        metric: the returned check's metric.
        batch_size: frames per forward pass.

    Returns:
        The check, with anchors in the order of the kept indices.
    """
    idx = np.asarray(indices, dtype=np.int64).reshape(-1)
    if len(idx) == 0:
        raise ValueError("build_anchors: indices is empty")
    labels = None if labels_column is None else np.asarray(dataset.column(labels_column))[idx]
    if per_class is not None:
        if labels is None:
            raise ValueError("build_anchors: per_class needs a labels_column")
        rng = np.random.default_rng(seed)
        keep = np.concatenate(
            [
                rng.choice(members, size=min(per_class, len(members)), replace=False)
                for members in (np.flatnonzero(labels == c) for c in np.unique(labels))
            ]
        )
        keep.sort()
        idx, labels = idx[keep], labels[keep]
    anchors = torch.from_numpy(embed_frames(encoder, dataset.frames(idx), batch_size=batch_size))
    return AnchorStateCheck.from_anchors(
        anchors.float(), None if labels is None else torch.from_numpy(labels), metric=metric
    )


def save_anchors(
    path: str | os.PathLike,
    check: AnchorStateCheck,
    *,
    dataset_hash: str | None = None,
    metadata: dict[str, Any] | None = None,
) -> Path:
    """Writes the anchors as an artifact (``save_encoder``); ``load_anchors`` reads it back."""
    return save_encoder(path, check, check.config(), dataset_hash=dataset_hash, metadata=metadata)


def _load(path: str | os.PathLike, cls: type[nn.Module], key: str) -> nn.Module:
    """Loads the artifact at ``path`` and checks it holds a ``cls``; errors name ``key``."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"{key}: no {cls.__name__} artifact at {path}")
    module = load_encoder(path)
    if not isinstance(module, cls):
        raise ValueError(f"{key}: {path} holds a {type(module).__name__}, not a {cls.__name__}")
    return module


def load_anchors(
    path: str | os.PathLike, *, metric: str = "l2", key: str = "anchors"
) -> AnchorStateCheck:
    """Reads an anchors artifact and sets its metric.

    Args:
        path: the artifact of ``save_anchors``.
        metric: ``"l2"`` or ``"cosine"``.
        key: the config key named in errors.
    """
    stored = _load(path, AnchorStateCheck, key)
    return AnchorStateCheck.from_anchors(stored.anchors, stored.labels, metric=metric)


class TemporalStateCheck(nn.Module):
    """Eq. 2.8 with the memory model's recurrent state, for a batch of B independent streams.

    Each ``step`` first predicts this step's latent from the previous output and the
    previous action, ``z_pred = MDNRNN.predict(z_hat_{t-1}, a_{t-1}, h_{t-1})`` (the mixture
    mean; eq. 2.8's "output of the LSTM at the previous time-step", computed once a_{t-1} is
    known), then scores the observation against it:

    - ``confidence="cosine"``: ``tau = cos(z_bar, z_pred)``, in [-1, 1];
    - ``confidence="mse"``: ``tau = exp(-mean_d (z_bar - z_pred)^2)``, in (0, 1]; rho = 0.8
      accepts a mean squared error up to -ln 0.8 = 0.223.

    Higher tau means more confident. ``tau >= rho`` keeps ``z_bar``, ``tau < rho`` (or no
    observation this step) uses ``z_pred``. The output is the next step's LSTM input, so the
    memory runs on what the policy sees. The first step after a reset has no prediction and
    keeps ``z_bar``. One step advances the memory by one of its training steps (one camera
    frame of the dataset it learned on).

    Args:
        memory: the trained MDN-LSTM (frozen, e.g. from ``load_encoder``).
        rho: the confidence threshold.
        confidence: ``"cosine"`` or ``"mse"``.
        snap: when given (ASC and TSC together), a prediction is replaced by its nearest
            anchor before it is scored or used (the thesis's closest match s_hat_t), so every
            output is an anchor.
    """

    def __init__(
        self,
        memory: MDNRNN,
        *,
        rho: float = 0.8,
        confidence: str = "cosine",
        snap: AnchorStateCheck | None = None,
    ) -> None:
        super().__init__()
        if snap is not None and snap.dim != memory.latent_dim:
            raise ValueError(
                f"TemporalStateCheck: anchors have dim {snap.dim}, the memory's latent_dim "
                f"is {memory.latent_dim}"
            )
        self.memory = memory.requires_grad_(False).eval()
        self.rho = float(rho)
        self.confidence = _check_choice("TemporalStateCheck.confidence", confidence, CONFIDENCES)
        self.snap = snap
        self._state: dict[str, torch.Tensor] | None = None

    @property
    def dim(self) -> int:
        return self.memory.latent_dim

    @property
    def last(self) -> torch.Tensor | None:
        """(B, D) the last outputs, or None before the first step."""
        return None if self._state is None else self._state["z"]

    def train(self, mode: bool = True) -> TemporalStateCheck:
        """Sets the mode; the memory stays in eval mode."""
        super().train(mode)
        self.memory.eval()
        return self

    def _device(self) -> torch.device:
        return next(self.memory.parameters()).device

    def _fresh(self, batch: int) -> dict[str, torch.Tensor]:
        m, device = self.memory, self._device()
        zeros = torch.zeros(m.num_layers, batch, m.hidden_dim, device=device)
        return {
            "h": zeros,
            "c": zeros.clone(),
            "z": torch.zeros(batch, m.latent_dim, device=device),
            "has": torch.zeros(batch, dtype=torch.bool, device=device),  # a previous output
            "used": torch.zeros(batch, dtype=torch.bool, device=device),
        }

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Forgets the history of the streams in ``mask`` (B,) bool, or of all (None).

        After ``reset()`` the next step may have another batch size.
        """
        if mask is None or self._state is None:
            self._state = None
            return
        mask = mask.reshape(-1).to(self._device(), torch.bool)
        if mask.shape[0] != len(self._state["z"]):
            raise ValueError(
                f"TemporalStateCheck.reset: mask has {mask.shape[0]} entries, the batch "
                f"has {len(self._state['z'])}"
            )
        fresh = self._fresh(mask.shape[0])
        for key, value in self._state.items():
            shape = [1] * value.ndim
            shape[1 if key in ("h", "c") else 0] = -1  # the LSTM state is (layers, B, hidden)
            self._state[key] = torch.where(mask.view(shape), fresh[key], value)

    def _tau(self, z_bar: torch.Tensor, z_pred: torch.Tensor) -> torch.Tensor:
        if self.confidence == "cosine":
            return F.cosine_similarity(z_bar, z_pred, dim=1)
        return torch.exp(-(z_bar - z_pred).pow(2).mean(dim=1))

    def step(
        self,
        z_bar: torch.Tensor | None,  # (B, D)
        action_prev: torch.Tensor,  # (B, A)
        *,
        observed: torch.Tensor | None = None,  # (B,)
        active: torch.Tensor | None = None,  # (B,)
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Advances every active stream by one step.

        Args:
            z_bar: (B, D) this step's (anchor-checked) embeddings, or None when no camera
                frame arrived for any stream.
            action_prev: (B, A) the action applied since the previous step.
            observed: (B,) bool, which streams have a frame this step (None: all, unless
                ``z_bar`` is None); ``z_bar`` rows of the others are ignored.
            active: (B,) bool, the streams that advance (None: all); the others keep their
                state and return their last output, as the untouched envs of a partial reset.

        Returns:
            ``(z_hat, used_observation, tau)``: (B, D) the outputs, (B,) bool whether each
            kept its observation, (B,) the confidence (NaN where nothing was compared: no
            prediction yet, no frame, or an inactive stream).

        Raises:
            ValueError: on wrong shapes, or when a stream has neither a frame nor a previous
                output to predict from.
        """
        batch = action_prev.shape[0]
        out_device = action_prev.device
        device = self._device()
        if action_prev.shape != (batch, self.memory.action_dim):
            raise ValueError(
                f"TemporalStateCheck: action_prev must have shape (B, {self.memory.action_dim}), "
                f"got {tuple(action_prev.shape)}"
            )
        if self._state is None:
            self._state = self._fresh(batch)
        state = self._state
        if len(state["z"]) != batch:
            raise ValueError(
                f"TemporalStateCheck: batch of {batch} after steps with {len(state['z'])} "
                "streams; reset() first"
            )

        def flags(mask: torch.Tensor | None, default: bool) -> torch.Tensor:
            if mask is None:
                return torch.full((batch,), default, dtype=torch.bool, device=device)
            return mask.reshape(-1).to(device, torch.bool)

        observed = flags(observed, z_bar is not None)
        active = flags(active, True)
        if z_bar is None:
            z_bar = torch.zeros(batch, self.dim, device=device)
        _check_latents("TemporalStateCheck: z_bar", z_bar, self.dim)
        z_bar = z_bar.to(device, torch.float32)
        has = state["has"]
        if (active & ~has & ~observed).any():
            raise ValueError(
                "TemporalStateCheck: a stream has no frame and no previous output to predict "
                "from (its first step after a reset needs an observation)"
            )
        with torch.no_grad():
            z_pred, (h, c) = self.memory.predict(
                state["z"], action_prev.to(device, torch.float32), (state["h"], state["c"])
            )
            if self.snap is not None:
                z_pred = self.snap(z_pred)[0]
        compared = active & has & observed
        tau = torch.where(compared, self._tau(z_bar, z_pred), torch.nan)
        used = observed & (~has | (tau >= self.rho))
        z_hat = torch.where(used[:, None], z_bar, z_pred)
        # Streams with no previous output fed nothing to the LSTM: their state stays zero.
        advance = (active & has)[None, :, None]
        self._state = {
            "h": torch.where(advance, h, state["h"]),
            "c": torch.where(advance, c, state["c"]),
            "z": torch.where(active[:, None], z_hat, state["z"]),
            "has": has | active,
            "used": torch.where(active, used, state["used"]),
        }
        return (
            self._state["z"].to(out_device),
            self._state["used"].to(out_device),
            tau.to(out_device),
        )


def _upstream_frozen_encoder(env: EnvBase | None, key: str) -> FrozenEncoder | None:
    """The nearest ``FrozenEncoder`` writing ``key`` among the transforms before this one."""
    while isinstance(env, TransformedEnv):
        t = env.transform
        for candidate in reversed(list(t) if isinstance(t, Compose) else [t]):
            if isinstance(candidate, FrozenEncoder) and candidate.out_key == key:
                return candidate
        env = env.base_env
    return None


class RobustnessTransform(Transform):
    """Applies ASC and/or TSC to the embedding ``FrozenEncoder`` writes, in place.

    The checks need the newest embedding alone, so the upstream ``FrozenEncoder`` must use
    ``num_stack=1`` (a stack of several is refused at construction: its older entries would
    stay unchecked). Its ``extra_keys`` vectors, which follow the embedding, pass through
    unchanged: the checks read and replace ``in_key[..., :D]``. Without a ``FrozenEncoder``
    before it (an env that writes embeddings itself), ``in_key`` must be exactly D wide.

    TSC reads the previous control, the (v, omega) applied before this observation, from
    ``control_key`` (zeros after a reset), and forgets the history of every env being reset.
    ``tsc_used_observation`` (*batch, 1) bool says whether each env's output is its own
    (checked) observation; it is always True without TSC.

    Like ``FrozenEncoder``, the transform keeps per-env state and follows one env stepped in
    order.

    Args:
        asc: the anchor check, or None.
        tsc: the temporal check, or None (not both None).
        in_key: the float32 (*batch, W) embedding observation.
        control_key: the (*batch, A) previous-control observation (read by TSC only).
        frame_key: an optional (*batch, 1) bool observation saying whether a new camera frame
            arrived this step; where it is False TSC uses its prediction (read by TSC only).
            None: every step has a frame.
    """

    def __init__(
        self,
        asc: AnchorStateCheck | None,
        tsc: TemporalStateCheck | None,
        *,
        in_key: str = "embedding",
        control_key: str = "control",
        frame_key: str | None = None,
    ) -> None:
        if asc is None and tsc is None:
            raise ValueError("RobustnessTransform: give asc, tsc or both (mode=none needs none)")
        if asc is not None and tsc is not None and asc.dim != tsc.dim:
            raise ValueError(
                f"RobustnessTransform: anchors have dim {asc.dim}, the memory's latent_dim is "
                f"{tsc.dim}"
            )
        keys = [in_key] + ([control_key] if tsc is not None else [])
        keys += [frame_key] if frame_key is not None and tsc is not None else []
        super().__init__(in_keys=keys, out_keys=[in_key, USED_KEY])
        self.asc, self.tsc = asc, tsc
        self.dim = (asc or tsc).dim
        self.in_key, self.control_key, self.frame_key = in_key, control_key, frame_key

    def set_container(self, container: Transform | EnvBase) -> None:
        """Attaches the transform and, once an env is known, checks its observations fit."""
        super().set_container(container)
        parent = self.parent
        if parent is not None:
            self.transform_observation_spec(parent.observation_spec.clone())

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        """Checks the embedding and control widths and adds ``tsc_used_observation``."""
        keys = list(observation_spec.keys())
        missing = [k for k in self.in_keys if k not in keys]
        if missing:
            raise KeyError(
                f"RobustnessTransform: the env has no observation {missing} (it has {keys})"
            )
        spec = observation_spec[self.in_key]
        batch, width = spec.shape[:-1], spec.shape[-1]
        frozen = _upstream_frozen_encoder(self.parent, self.in_key)
        if frozen is not None and frozen.num_stack != 1:
            raise ValueError(
                f"RobustnessTransform: FrozenEncoder stacks num_stack={frozen.num_stack} "
                f"embeddings in {self.in_key!r}; the checks need num_stack=1 "
                "(env.embedding_stack=1)"
            )
        if width < self.dim or (frozen is None and width != self.dim):
            raise ValueError(
                f"RobustnessTransform: {self.in_key!r} has width {width}, the checks take "
                f"{self.dim}-dim embeddings"
            )
        if self.tsc is not None:
            control = observation_spec[self.control_key].shape
            if control != (*batch, self.tsc.memory.action_dim):
                raise ValueError(
                    f"RobustnessTransform: {self.control_key!r} must have shape "
                    f"{(*batch, self.tsc.memory.action_dim)}, got {tuple(control)}"
                )
        observation_spec[USED_KEY] = Binary(
            n=1, shape=(*batch, 1), dtype=torch.bool, device=spec.device
        )
        return observation_spec

    def _checked(self, td: TensorDictBase, *, reset: torch.Tensor | None) -> TensorDictBase:
        """Checks ``td``'s embeddings; ``reset``: None for a step, else the (N,) envs reset."""
        embedding = td.get(self.in_key)  # (*batch, W)
        batch = embedding.shape[:-1]
        flat = embedding.reshape(-1, embedding.shape[-1])
        z = flat[:, : self.dim]
        if self.asc is not None:
            z = self.asc(z)[0].to(flat)
        used = torch.ones(flat.shape[0], dtype=torch.bool, device=flat.device)
        if self.tsc is not None:
            observed = None
            if self.frame_key is not None:
                observed = td.get(self.frame_key).reshape(-1)
            if reset is None:
                control = td.get(self.control_key).reshape(flat.shape[0], -1)
                z, used, _ = self.tsc.step(z, control, observed=observed)
            else:
                # A reset starts a stream: no previous action, no prediction.
                control = torch.zeros(flat.shape[0], self.tsc.memory.action_dim)
                active = None if reset.all() else reset
                self.tsc.reset(active)
                z, used, _ = self.tsc.step(z, control, observed=observed, active=active)
        out = torch.cat([z.to(flat), flat[:, self.dim :]], dim=1)
        td.set(self.in_key, out.reshape(*batch, -1))
        return td.set(USED_KEY, used.to(flat.device).reshape(*batch, 1))

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        n = tensordict_reset.get(self.in_key).shape[:-1].numel()
        flags = tensordict.get("_reset", None)
        last = None if self.tsc is None else self.tsc.last
        # A partial reset needs a history of this batch size to keep for the other envs.
        if flags is None or last is None or len(last) != n:
            reset = torch.ones(n, dtype=torch.bool)
        else:
            reset = flags.reshape(-1).to(torch.bool)
        return self._checked(tensordict_reset, reset=reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self.tsc is not None and self.tsc.last is None:
            raise RuntimeError("RobustnessTransform: the env was stepped before its first reset")
        return self._checked(next_tensordict, reset=None)


def make_robustness(
    mode: str,
    *,
    anchors_path: str | os.PathLike | None = None,
    memory_path: str | os.PathLike | None = None,
    rho: float = 0.8,
    confidence: str = "cosine",
    metric: str = "l2",
    frame_key: str | None = None,
) -> RobustnessTransform | None:
    """Builds the robustness transform of a ``conf/robustness`` option.

    Args:
        mode: ``"none"`` (no transform), ``"asc"``, ``"tsc"`` or ``"asc_tsc"`` (anchors first,
            and predictions snapped to anchors too).
        anchors_path: an anchors artifact (``save_anchors``), for the modes with ASC.
        memory_path: a memory artifact (``memory.pt`` of ``navlab-pretrain objective=mdn_rnn``),
            for the modes with TSC.
        rho: TSC's confidence threshold.
        confidence: TSC's confidence, ``"cosine"`` or ``"mse"``.
        metric: ASC's nearest-anchor metric, ``"l2"`` or ``"cosine"``.
        frame_key: ``RobustnessTransform``'s frame_key.

    Returns:
        The transform, or None for ``mode="none"``.

    Raises:
        ValueError: an unknown mode, or a path the mode needs is missing.
        FileNotFoundError: a path names no file.
    """
    _check_choice("robustness.mode", mode, MODES)
    if mode == "none":
        return None
    asc = tsc = None
    if "asc" in mode:
        if anchors_path is None:
            raise ValueError(f"robustness.anchors: mode={mode} needs an anchors artifact path")
        asc = load_anchors(anchors_path, metric=metric, key="robustness.anchors")
    if "tsc" in mode:
        if memory_path is None:
            raise ValueError(f"robustness.memory: mode={mode} needs a memory artifact path")
        memory = _load(memory_path, MDNRNN, "robustness.memory")
        tsc = TemporalStateCheck(memory, rho=rho, confidence=confidence, snap=asc)
    return RobustnessTransform(asc, tsc, frame_key=frame_key)
