"""The navir model file: a tagged state dict that loads without executing pickled code.

A model file (``.pt``) is a ``torch.save`` of a plain dict::

    {"format": "navir-avsr-model", "format_version": 1,
     "config": {...},            # NavirAVSR config, feature config, quant scheme (JSON-able)
     "state_dict": {...},        # tensors (fp32, or fp16 for shipped files)
     "extra": {...}}             # training state for checkpoints (optimizer, step), optional

It is read with ``torch.load(weights_only=True)``, which refuses any pickled
object other than tensors and plain containers, so a hostile file cannot run
code.  A shipped model also has a JSON *card* beside it (``<name>.json``) with
the same config and the metrics; the config inside the ``.pt`` is what the
loader trusts, the card is for people.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch

from navir_avsr.errors import NavirError
from navir_avsr.media.clip import atomic_write

__all__ = ["FORMAT", "FORMAT_VERSION", "ModelFileError", "save_model_file", "load_model_file", "build_model",
           "with_filler"]

FORMAT = "navir-avsr-model"
FORMAT_VERSION = 1


class ModelFileError(NavirError, ValueError):
    """A file that is not a navir model, is corrupt, or does not match its config."""


def save_model_file(path: str | os.PathLike, model: torch.nn.Module, config: dict, *, half: bool = False,
                    extra: dict | None = None) -> Path:
    """Write ``model``'s state dict and ``config`` atomically (readers never see a partial file).

    Args:
        half: store floating tensors as fp16 (shipped models: half the size;
            the loader casts back to fp32).
        extra: more plain data (optimizer state, step counters) for checkpoints.
    """
    json.dumps(config)  # the config must stay plain data, or the safe loader would refuse it later
    state = {k: (v.detach().half() if half and v.is_floating_point() else v.detach()).clone()
             for k, v in model.state_dict().items()}
    blob: dict[str, Any] = {"format": FORMAT, "format_version": FORMAT_VERSION, "config": config,
                            "state_dict": state, "extra": extra or {}}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda p: torch.save(blob, p))
    return path


def load_model_file(path: str | os.PathLike) -> dict:
    """The dict of a navir model file, checked (see the module docstring).

    Raises:
        ModelFileError: missing file, not a torch file, unsafe pickle content,
            truncated/corrupt data, or a dict without the navir tag.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"no model file at {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises UnpicklingError, RuntimeError, EOFError, ... for bad files
        raise ModelFileError(f"{path} is not a readable navir model file (corrupt, truncated, or not ours): "
                             f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ModelFileError(f"{path} is a torch file but not a navir model (no {FORMAT!r} tag)")
    if blob.get("format_version") != FORMAT_VERSION:
        raise ModelFileError(f"{path}: model format version {blob.get('format_version')!r}, "
                             f"this navir reads version {FORMAT_VERSION}")
    if not isinstance(blob.get("config"), dict) or not isinstance(blob.get("state_dict"), dict):
        raise ModelFileError(f"{path}: navir model file without config or weights")
    return blob


def build_model(blob: dict, *, source: str = "model") -> torch.nn.Module:
    """A :class:`NavirAVSR` from a loaded model dict, quantized as its config says, weights in fp32.

    Raises:
        ModelFileError: a config the model cannot be built from, or weights that do not fit it.
    """
    from .nn.navir import NavirAVSR
    from .nn.quant import set_quantized

    cfg = blob["config"]
    try:
        model = NavirAVSR.from_config(cfg["model"])
        if cfg.get("quant"):
            set_quantized(model, cfg["quant"])
    except Exception as exc:
        raise ModelFileError(f"{source}: cannot build the model from its config: {exc}") from None
    state = {k: (v.float() if v.is_floating_point() else v) for k, v in blob["state_dict"].items()}
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise ModelFileError(f"{source}: weights do not match the model config: {str(exc).splitlines()[0]}") from None
    for k, v in state.items():
        if v.is_floating_point() and not torch.isfinite(v).all():
            raise ModelFileError(f"{source}: weight {k!r} holds NaN or infinite values")
    model.eval()
    return model


def with_filler(blob: dict, *, seed: int = 0) -> dict:
    """A float model dict whose model emits the filler token too (one more logit, the last), the rest
    unchanged: what a run that adds chatter (``--chatter-p``) starts from a model without it.

    The filler's logit of each head is new: weights drawn like the head's other rows (normal, their
    spread), bias the mean of the word biases. A fusion head gets one in each of its three heads,
    inside the head's own block (:class:`~navir_avsr.model.nn.navir.FusionHead`). A model that has the
    filler already comes back as it is.

    Raises:
        ModelFileError: a quantized model (its ranges were calibrated on the old head).
    """
    from .nn.navir import FUSION_HEADS

    cfg = blob["config"]
    model_cfg = dict(cfg["model"])
    if model_cfg.get("filler"):
        return blob
    if cfg.get("quant"):
        raise ModelFileError("a quantized model cannot grow the filler token: add chatter to its float run "
                             "(--chatter-p), then quantize")
    V = int(model_cfg["vocab_size"])
    state = dict(blob["state_dict"])
    last = max(int(k.split(".")[2]) for k in state if k.startswith("head.layers.") and k.endswith(".fc.weight"))
    wk, bk = f"head.layers.{last}.fc.weight", f"head.layers.{last}.fc.bias"
    w, b = state[wk].float(), state[bk].float()
    gen = torch.Generator().manual_seed(seed)
    blocks = len(FUSION_HEADS) if model_cfg.get("fusion") else 1  # a fusion head's heads, then its gate
    rows_w, rows_b = [], []
    for i in range(blocks):
        bw, bb = w[i * V:(i + 1) * V], b[i * V:(i + 1) * V]
        live = bw.abs().sum(0) > 0  # the block's own hidden units (a fusion head masks the others)
        new = torch.zeros(1, w.shape[1])
        new[0, live] = torch.randn(int(live.sum()), generator=gen) * float(bw[:, live].std())
        rows_w += [bw, new]
        rows_b += [bb, bb[1:].mean().view(1)]
    rows_w.append(w[blocks * V:])
    rows_b.append(b[blocks * V:])
    state[wk], state[bk] = torch.cat(rows_w), torch.cat(rows_b)
    model_cfg.update(vocab_size=V + 1, filler=True)
    return {**blob, "config": {**cfg, "model": model_cfg}, "state_dict": state}
