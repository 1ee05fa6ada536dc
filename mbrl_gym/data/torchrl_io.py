"""Episodes as a TorchRL TensorDict in ``MinariExperienceReplay``'s layout, and a replay buffer over them.

TorchRL 0.14.1's ``MinariExperienceReplay(..., load_from_local_minari=True)`` reads our datasets' structure
correctly but returns zeros: it fills a TensorDict and then calls ``memmap_like``, which makes an empty
memory-mapped copy. ``replay_buffer`` gives the same rows, filled, until that is fixed upstream.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mbrl_gym.data.episode import Episode


def to_tensordict(episodes: Sequence[Episode]):
    """One row per step in TorchRL's offline layout.

    Keys: ``observation``, ``action``, ``episode``, ``info/<key>``, and under ``next``: ``observation``,
    ``reward``, ``terminated``, ``truncated``, ``done`` (each ``[N, 1]``) and ``info/<key>``. As TorchRL
    does, per-observation infos (``state``) give ``info`` at the step's start and ``next/info`` at its
    end; per-step infos (``dense_reward``) are the step's own under ``next/info`` and the previous step's
    (0 at an episode start) under ``info``.
    """
    import torch
    from tensordict import TensorDict

    if not episodes:
        raise ValueError("no episodes to convert")
    keys = set(episodes[0].infos)
    for e in episodes[1:]:
        keys &= set(e.infos)
    info, next_info = {}, {}
    for key in sorted(keys):
        now, later = [], []
        for e in episodes:
            value = np.asarray(e.infos[key])
            if len(value) == len(e):  # per step: pad the front, as TorchRL does for infos missing at reset
                value = np.concatenate([np.zeros_like(value[:1]), value])
            if len(value) != len(e) + 1:
                break
            now.append(value[:-1])
            later.append(value[1:])
        else:
            info[key] = torch.as_tensor(np.concatenate(now))
            next_info[key] = torch.as_tensor(np.concatenate(later))

    def cat(get) -> Any:
        return torch.as_tensor(np.concatenate([get(e) for e in episodes]))

    n = sum(len(e) for e in episodes)
    terminated = cat(lambda e: e.terminations).reshape(n, 1)
    truncated = cat(lambda e: e.truncations).reshape(n, 1)
    return TensorDict(
        {
            "observation": cat(lambda e: e.observations[:-1]),
            "action": cat(lambda e: e.actions),
            "episode": cat(lambda e: np.full(len(e), -1 if e.id is None else e.id, dtype=np.int64)),
            "info": TensorDict(info, batch_size=[n]),
            "next": TensorDict(
                {
                    "observation": cat(lambda e: e.observations[1:]),
                    "reward": cat(lambda e: e.rewards).reshape(n, 1),
                    "terminated": terminated,
                    "truncated": truncated,
                    "done": terminated | truncated,
                    "info": TensorDict(next_info, batch_size=[n]),
                },
                batch_size=[n],
            ),
        },
        batch_size=[n],
    )


def replay_buffer(episodes: Sequence[Episode], batch_size: int | None = None, **kwargs: Any):
    """A TorchRL ``TensorDictReplayBuffer`` over ``to_tensordict`` (kwargs: ``sampler``, ``transform``...).

    ``batch_size`` is the default of ``sample()``; None when every caller says how many it wants
    (``mbrl_gym.integrations.torchrl.ReplayBufferSampler`` does). For multi-step windows pass
    ``sampler=SliceSampler(num_slices=..., strict_length=True)``: it slices along the ``episode`` key.
    """
    from torchrl.data import TensorDictReplayBuffer
    from torchrl.data.replay_buffers import ImmutableDatasetWriter, TensorStorage

    storage = TensorStorage(to_tensordict(episodes))
    return TensorDictReplayBuffer(storage=storage, writer=ImmutableDatasetWriter(), batch_size=batch_size, **kwargs)
