"""Saving and loading the network weights as safetensors (never pickle)."""

import json
from collections.abc import Mapping
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from sq2img.decompose.network.model import SuperDec
from sq2img.errors import Sq2imgError
from sq2img.io import atomic_path

DEFAULT_WEIGHTS = Path(__file__).parent / "weights" / "superdec_small.safetensors"


def save_weights(model: SuperDec, path: str | Path, metadata: Mapping[str, str] | None = None) -> None:
    """Write ``model``'s parameters (float32) and its config to ``path`` atomically.

    Parameters
    ----------
    model : SuperDec
    path : str or Path
        Destination ``.safetensors`` file.
    metadata : dict of str, optional
        Extra string metadata (steps, training time).
    """
    tensors = {k: v.detach().to("cpu", torch.float32).contiguous() for k, v in model.state_dict().items()}
    meta = {"config": json.dumps(model.config), **(metadata or {})}
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=meta)


def load_model(path: str | Path | None = None, device: str | torch.device = "cpu") -> SuperDec:
    """The SuperDec network with weights from a safetensors file, in eval mode.

    Parameters
    ----------
    path : str or Path, optional
        Weights file; the shipped ``superdec_small.safetensors`` when omitted.
    device : str or torch.device

    Returns
    -------
    SuperDec

    Raises
    ------
    Sq2imgError
        When the file is missing or not a SuperDec safetensors file.
    """
    path = Path(path) if path is not None else DEFAULT_WEIGHTS
    if not path.is_file():
        raise Sq2imgError(
            f"decomposer weights not found: {path}: reinstall sq2img or train them"
            " with python -m sq2img.decompose.network.train"
        )
    try:
        with safe_open(str(path), framework="pt", device="cpu") as handle:
            config = json.loads(handle.metadata().get("config", "{}"))
            tensors = {k: handle.get_tensor(k) for k in handle.keys()}
    except Exception as exc:  # safetensors raises several types for corrupt files
        raise Sq2imgError(f"cannot read decomposer weights {path}: {exc}: re-export them with --export") from exc
    for key in ("voxel_channels", "voxel_resolutions"):
        if key in config:
            config[key] = tuple(config[key])
    model = SuperDec(config)
    missing, unexpected = model.load_state_dict(tensors, strict=False)
    if missing or unexpected:
        raise Sq2imgError(
            f"decomposer weights {path} do not match the network (missing {len(missing)},"
            f" unexpected {len(unexpected)} tensors): re-export them"
        )
    return model.to(device).eval()
