"""Energy estimate of the recognizer (paper Section VI): MACs, firing rate, E_ANN and E_SNN.

E_ANN = MACs x 3.7 pJ (a 32-bit float multiply-accumulate, Horowitz 45 nm);
E_SNN = MACs x firing rate x 0.9 pJ (an accumulate fired only by a non-zero
event).  MACs are counted per Akida layer from the shapes a forward pass
actually sees:

* conv: ``Ho*Wo*O * C*k*k``; separable: ``Ho*Wo*C*k*k`` (depthwise) +
  ``Ho*Wo*C*O`` (pointwise); dense: ``I*O`` (a global pool before it is a
  sum, not counted).
* *per window* is what the chip computes for one window on its own: W
  frames through the image encoder, the temporal encoder, one spectrogram
  window, the head.  *Per sentence* is all the windows of the clip, each run
  on its own, as the chip does.  The CPU emulation shares each frame's image
  embedding between the ~W/S windows that hold it; that lower count is
  reported separately (``per_sentence_shared_frames``).

The firing rate is measured on the QAT model's quantized activations on real
clips (:func:`navir_avsr.model.nn.quant.firing_rates`, the ``mean`` over all
activations).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch

__all__ = ["E_MAC_ANN_PJ", "E_AC_SNN_PJ", "PAPER", "block_macs", "count_macs", "EnergyEstimate", "estimate",
           "energy_table", "sentence_features"]

E_MAC_ANN_PJ = 3.7
E_AC_SNN_PJ = 0.9

#: Paper, video-only model on GRID (Section VI).
PAPER = {"model": "video (GRID, paper)", "params": 1.49e6, "gflops_per_sentence": 2.24, "e_ann_mj": 4.15,
         "firing_rate": 0.2755, "e_snn_uj": 314.92, "ratio": 13.17}


def block_macs(block, in_shape: Sequence[int], out_shape: Sequence[int]) -> int:
    """MACs of one Akida block for one sample, from its input and output shapes (batch dim excluded)."""
    from navir_avsr.model.nn.layers import AkidaConv, AkidaDense, AkidaSeparable

    if isinstance(block, AkidaConv):
        c = block.conv.in_channels
        o, ho, wo = out_shape
        return ho * wo * o * c * block.kernel * block.kernel
    if isinstance(block, AkidaSeparable):
        c = block.dw.in_channels
        o, ho, wo = out_shape
        return ho * wo * c * block.kernel * block.kernel + ho * wo * c * o
    if isinstance(block, AkidaDense):
        return block.fc.in_features * block.fc.out_features
    raise TypeError(f"cannot count MACs of {type(block).__name__}")


@torch.no_grad()
def count_macs(module: torch.nn.Module, *args, **kwargs) -> dict[str, int]:
    """MACs per sample of every Akida block under ``module`` for one forward call.

    Returns ``{block name: MACs for one sample of its input batch}`` (the
    batch here is frames for the image encoder, windows elsewhere).
    """
    from navir_avsr.model.nn.quant import qat_blocks

    out: dict[str, int] = {}
    hooks = []
    for name, b in qat_blocks(module):
        def hook(m, inp, res, name=name):
            out[name] = block_macs(m, tuple(inp[0].shape[1:]), tuple(res.shape[1:]))

        hooks.append(b.register_forward_hook(hook))
    was = module.training
    module.eval()
    try:
        module(*args, **kwargs)
    finally:
        for h in hooks:
            h.remove()
        module.train(was)
    return out


@dataclass
class EnergyEstimate:
    """Figures for one model on one clip length."""

    name: str
    modality: str
    params: int
    macs_per_window: int
    windows: int
    macs_per_sentence: int
    macs_per_sentence_shared_frames: int
    firing_rate: float | None
    parts: dict

    @property
    def e_ann_j(self) -> float:
        return self.macs_per_sentence * E_MAC_ANN_PJ * 1e-12

    @property
    def e_snn_j(self) -> float | None:
        return None if self.firing_rate is None else self.macs_per_sentence * self.firing_rate * E_AC_SNN_PJ * 1e-12

    def to_dict(self) -> dict:
        return {"name": self.name, "modality": self.modality, "params": self.params,
                "macs_per_window": self.macs_per_window, "windows": self.windows,
                "macs_per_sentence": self.macs_per_sentence,
                "macs_per_sentence_shared_frames": self.macs_per_sentence_shared_frames,
                "gflops_per_sentence": 2 * self.macs_per_sentence / 1e9, "firing_rate": self.firing_rate,
                "e_ann_mj": self.e_ann_j * 1e3, "e_snn_uj": None if self.e_snn_j is None else self.e_snn_j * 1e6,
                "ratio": None if not self.e_snn_j else self.e_ann_j / self.e_snn_j, "parts": self.parts}


def sentence_features(features, seconds: float = 3.0):
    """The windows of a ``seconds``-long sentence under a feature config, for counting MACs.

    Seeded noise audio and random lip frames: only the window count and shapes matter.
    """
    import numpy as np

    from navir_avsr.media.spec import LIP_SHAPE, SAMPLE_RATE
    from navir_avsr.model.features import extract

    rng = np.random.default_rng(0)
    n_frames = int(round(seconds * features.fps))
    return extract((0.1 * rng.standard_normal(int(seconds * SAMPLE_RATE))).astype(np.float32), SAMPLE_RATE,
                   rng.integers(0, 256, (n_frames, *LIP_SHAPE), dtype=np.uint8), features)


def estimate(model, feats, *, name: str = "model", rate_batches=None) -> EnergyEstimate:
    """MACs of ``model`` on the windows of ``feats`` (a ClipFeatures) and its firing rate.

    Args:
        rate_batches: model-input dicts of real clips for the firing rate (QAT
            models only; None or a float model: no rate, no E_SNN).
    """
    from navir_avsr.model.nn.navir import model_inputs
    from navir_avsr.model.nn.quant import firing_rates, is_quantized

    x, counts = model_inputs(model, [feats])
    n = counts[0]
    W = feats.frame_index.shape[1]
    parts: dict[str, int] = {}
    per_window = 0
    shared = 0
    if model.uses_video:
        img = sum(count_macs(model.image_encoder, x["frames"][:1]).values())
        emb = model.image_encoder(x["frames"][:1]).detach()
        vid = sum(count_macs(model.video_encoder, emb[torch.zeros((1, W), dtype=torch.long)]).values())
        parts.update(image_encoder_per_frame=img, video_encoder_per_window=vid)
        per_window += W * img + vid
        shared += x["frames"].shape[0] * img + n * vid
    if model.uses_audio:
        sp = sum(count_macs(model.spec_encoder, x["spec"][:1]).values())
        parts["spec_encoder_per_window"] = sp
        per_window += sp
        shared += n * sp
    dims = sum(d for d in ((model.video_encoder.dim if model.uses_video else 0),
                           (model.spec_encoder.dim if model.uses_audio else 0)))
    head = sum(count_macs(model.head, torch.zeros(1, dims)).values())
    parts["head_per_window"] = head
    per_window += head
    shared += n * head
    rate = None
    if rate_batches is not None and is_quantized(model):
        rate = float(firing_rates(model, rate_batches)["mean"])
    params = int(sum(p.numel() for p in model.parameters()))
    return EnergyEstimate(name, model.modality, params, per_window, n, per_window * n, shared, rate, parts)


def _fmt(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def energy_table(rows: Sequence[EnergyEstimate | Mapping]) -> str:
    """Markdown table of estimates, with the paper's row last."""
    lines = ["| Model | Params (M) | MACs / window (M) | Windows | GFLOPs / sentence | E_ANN (mJ) | Firing rate (%) "
             "| E_SNN (uJ) | E_ANN / E_SNN |", "|" + "---|" * 9]
    for r in rows:
        d = r.to_dict() if isinstance(r, EnergyEstimate) else dict(r)
        lines.append(f"| {d['name']} | {d['params'] / 1e6:.3f} "
                     f"| {_fmt(d.get('macs_per_window') and d['macs_per_window'] / 1e6, '.2f')} "
                     f"| {_fmt(d.get('windows'), 'd')} | {d['gflops_per_sentence']:.3f} | {d['e_ann_mj']:.3f} "
                     f"| {_fmt(d['firing_rate'] and 100 * d['firing_rate'], '.2f')} | {_fmt(d['e_snn_uj'], '.2f')} "
                     f"| {_fmt(d['ratio'], '.2f')} |")
    p = PAPER
    lines.append(f"| {p['model']} | {p['params'] / 1e6:.2f} | n/a | n/a | {p['gflops_per_sentence']:.2f} "
                 f"| {p['e_ann_mj']:.2f} "
                 f"| {100 * p['firing_rate']:.2f} | {p['e_snn_uj']:.2f} | {p['ratio']:.2f} |")
    return "\n".join(lines)
