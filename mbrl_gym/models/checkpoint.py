"""Saving and loading trained ensembles: weights plus everything needed to rebuild and check them."""

from __future__ import annotations

import io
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
    must match (observation layout, action substeps); it is returned by ``load_model``.
    """
    path = Path(path)
    atomic_write_bytes(path, model_bytes(model, meta))
    readable = {"format": FORMAT, **_header(model), "meta": meta}
    atomic_write_json(path.with_suffix(".json"), readable)


def model_bytes(model: DynamicsEnsemble, meta: dict[str, Any]) -> bytes:
    """The content of a ``save_model`` checkpoint file, for containers of their own (a saved agent's zip)."""
    payload = {
        "format": FORMAT,
        **_header(model),
        "meta": meta,
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
    }
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return buffer.getvalue()


def _header(model: DynamicsEnsemble) -> dict[str, Any]:
    return {"model_config": model.config.to_dict(), "obs_dim": model.obs_dim, "action_dim": model.action_dim}


def checkpoint_path(path: str | Path) -> Path:
    """The checkpoint file a user means by ``path``: ``model.pt`` itself or the run folder holding it."""
    path = Path(path)
    return path / "model.pt" if path.is_dir() else path


def load_torch_file(path: str | Path, map_location: str | torch.device, problem: str, remedy: str) -> Any:
    """``torch.load`` of one of our own files, with a one-line ``ValueError`` naming the file where it cannot
    be read (a truncated copy, a full disk at write time, another program's file).

    Args:
        path: the file.
        map_location: where its tensors go (a device already checked with ``resolve_device``, so that a
            failure here is the file's).
        problem: what the file is not, e.g. ``"not a readable mbrl_gym model checkpoint"``.
        remedy: what the user can do about it, e.g. ``"delete it to start the training over"``.
    """
    try:
        return torch.load(path, map_location=map_location, weights_only=False)
    except FileNotFoundError:
        raise
    except Exception as error:  # noqa: BLE001  (truncated zip, unpickling errors, ...: all mean a bad file)
        reason = " ".join(str(error).split())  # torch's messages span lines; ours is one
        raise ValueError(f"{path} is {problem} ({type(error).__name__}: {reason}); {remedy}") from None


def load_model(
    path: str | Path, device: str | torch.device = "cpu", *, remedy: str = "retrain it (mbrl-gym train-model)"
) -> tuple[DynamicsEnsemble, dict[str, Any]]:
    """The ensemble saved at ``path`` (``model.pt`` or its run folder) and its metadata.

    Args:
        path: the checkpoint or its run folder.
        device: where the model goes (a checked device: see ``mbrl_gym.common.device.resolve_device``).
        remedy: the advice that ends the error of a corrupt or foreign file.

    Raises:
        FileNotFoundError: nothing at ``path``.
        ValueError: a corrupt or foreign file, one line naming it.
    """
    path = checkpoint_path(path)
    if not path.exists():
        raise FileNotFoundError(f"no model at {path}")
    payload = load_torch_file(path, device, "not a readable mbrl_gym model checkpoint", remedy)
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path} is not an mbrl_gym dynamics model (expected format {FORMAT}); {remedy}")
    model = DynamicsEnsemble(ModelConfig.from_dict(payload["model_config"]), payload["obs_dim"], payload["action_dim"])
    try:
        model.load_state_dict(payload["state_dict"])
    except RuntimeError as error:
        reason = " ".join(str(error).split())
        raise ValueError(f"{path}: weights do not fit the stored configuration ({reason}); {remedy}") from None
    return model.to(device).eval(), payload["meta"]
