"""Saving and loading trained ensembles: weights plus everything needed to rebuild and check them."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import torch

from mbrl_gym.common.io import atomic_write_bytes, atomic_write_json
from mbrl_gym.models.config import ModelConfig
from mbrl_gym.models.ensemble import DynamicsEnsemble

FORMAT = "mbrl_gym.dynamics_ensemble/1"


def save_model(model: DynamicsEnsemble, path: str | Path, meta: dict[str, Any]) -> None:
    """Write ``path`` (torch) and ``path`` with suffix ``.json`` (the same metadata, readable).

    ``meta`` should name the task, the data's control step and anything a user of the model
    must match (observation layout, action substeps); it is returned by :func:`load_model`.
    """
    path = Path(path)
    payload = {
        "format": FORMAT,
        "model_config": model.config.to_dict(),
        "obs_dim": model.obs_dim,
        "action_dim": model.action_dim,
        "meta": meta,
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
    }
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    atomic_write_bytes(path, buffer.getvalue())
    readable = {k: v for k, v in payload.items() if k != "state_dict"}
    atomic_write_json(path.with_suffix(".json"), readable)


def checkpoint_path(path: str | Path) -> Path:
    """The checkpoint file a user means by ``path``: ``model.pt`` itself or the run folder holding it."""
    path = Path(path)
    return path / "model.pt" if path.is_dir() else path


def load_model(path: str | Path, device: str | torch.device = "cpu") -> tuple[DynamicsEnsemble, dict[str, Any]]:
    """The ensemble saved at ``path`` (``model.pt`` or its run folder) and its metadata; corrupt or
    foreign files raise ``ValueError``."""
    path = checkpoint_path(path)
    if not path.exists():
        raise FileNotFoundError(f"no model at {path}")
    try:
        payload = torch.load(path, map_location=device, weights_only=False)
    except Exception as error:  # truncated zip, pickle errors, ...
        raise ValueError(
            f"{path} is not a readable mbrl_gym model checkpoint ({type(error).__name__}: {error})"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path} is not an mbrl_gym dynamics model (expected format {FORMAT})")
    model = DynamicsEnsemble(ModelConfig.from_dict(payload["model_config"]), payload["obs_dim"], payload["action_dim"])
    try:
        model.load_state_dict(payload["state_dict"])
    except RuntimeError as error:
        raise ValueError(f"{path}: weights do not fit the stored configuration ({error})") from None
    return model.to(device).eval(), payload["meta"]


def read_meta(path: str | Path) -> dict[str, Any]:
    """The readable metadata next to a checkpoint, without loading weights."""
    return json.loads(Path(path).with_suffix(".json").read_text())
