"""The NAVIR recognizer: image, temporal-video and spectrogram encoders, predictor head.

Per window (docs/reference.md section 3): the frames of the video window go through
the per-frame :class:`ImageEncoder` and then the :class:`TemporalVideoEncoder`;
the spectrogram window through the :class:`SpectrogramEncoder`; the embeddings
are concatenated and the :class:`PredictorHead` gives logits over the
vocabulary (index 0 the CTC blank).

For CPU speed the image encoder runs once per *frame*, not once per window:
with a step of S frames and a window of W, every frame belongs to about W/S
windows, and the windows gather their frames' embeddings by index
(``frame_index``).  This is exact, not an approximation, because the image
encoder sees one frame at a time.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Literal

import numpy as np
import torch
from torch import nn

from .akidanet import AkidaNet
from .layers import AkidaBlock, AkidaConv, AkidaDense

if TYPE_CHECKING:
    from ..features import ClipFeatures

__all__ = [
    "Modality",
    "MODALITIES",
    "ImageEncoder",
    "TemporalVideoEncoder",
    "SpectrogramEncoder",
    "PredictorHead",
    "NavirAVSR",
    "collate",
    "model_inputs",
]

Modality = Literal["audio", "video", "av"]
MODALITIES: tuple[str, ...] = ("audio", "video", "av")


def _as_unit(x: torch.Tensor) -> torch.Tensor:
    """uint8 (or float holding 0..255) -> float in [0, 1]: AkidaNet's input Rescaling.

    Channels-last memory: oneDNN's CPU convolutions run 1.5-3x faster on it
    for these small-channel layers (bench/avsr_model.py).
    """
    return (x.float() * (1.0 / 255.0)).contiguous(memory_format=torch.channels_last)


class ImageEncoder(nn.Module):
    """AkidaNet on one grey lip frame -> 128-d embedding (GAP, dense, ReLU6).

    Input (F, 1, H, W) uint8 values; output (F, dim).
    """

    def __init__(self, alpha: float = 0.25, dim: int = 128):
        super().__init__()
        self.backbone = AkidaNet(alpha, in_channels=1)
        self.proj = AkidaDense(self.backbone.out_channels, dim, act="relu6", pool=True)
        self.dim = dim

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.proj(self.backbone(_as_unit(frames)))


class TemporalVideoEncoder(nn.Module):
    """(N, T, F) per-frame embeddings -> (N, D) window embedding.

    The stack is laid out as an image of height T, width 1 and F channels, so
    the chip's 2-D convolution acts as a temporal one (paper Appendix B):
    three 3x3 'same' conv blocks of 64/96/128*alpha filters, global average
    pool, dropout 0.03, dense to D, BN + ReLU6.
    """

    def __init__(self, in_dim: int = 128, alpha: float = 0.5, dim: int = 128, dropout: float = 0.03):
        super().__init__()
        f = [max(1, int(n * alpha)) for n in (64, 96, 128)]
        self.convs = nn.Sequential(
            AkidaConv(in_dim, f[0], 3, 1, act="relu"),
            AkidaConv(f[0], f[1], 3, 1, act="relu"),
            AkidaConv(f[1], f[2], 3, 1, act="relu"),
        )
        self.proj = AkidaDense(f[2], dim, act="relu6", pool=True, bn=True, dropout=dropout)
        self.dim = dim

    def forward(self, emb: torch.Tensor) -> torch.Tensor:
        x = emb.transpose(1, 2).unsqueeze(-1)  # (N, F, T, 1)
        return self.proj(self.convs(x))


class SpectrogramEncoder(nn.Module):
    """AkidaNet on one (1, n_mels, A) log-mel window (uint8 values) -> 512-d embedding."""

    def __init__(self, alpha: float = 0.25, dim: int = 512):
        super().__init__()
        self.backbone = AkidaNet(alpha, in_channels=1)
        self.proj = AkidaDense(self.backbone.out_channels, dim, act="relu6", pool=True)
        self.dim = dim

    def forward(self, spec: torch.Tensor) -> torch.Tensor:
        return self.proj(self.backbone(_as_unit(spec)))


class PredictorHead(nn.Module):
    """Concatenated embeddings -> hidden dense ReLU6 layers -> V logits (blank included)."""

    def __init__(self, in_dim: int, vocab_size: int, hidden: Sequence[int] = (256,)):
        super().__init__()
        layers: list[AkidaBlock] = []
        d = in_dim
        for h in hidden:
            layers.append(AkidaDense(d, h, act="relu6"))
            d = h
        layers.append(AkidaDense(d, vocab_size, act="none"))
        self.layers = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layers(x)


class NavirAVSR(nn.Module):
    """Windows -> logits for one modality (``audio``, ``video`` or ``av``).

    Args:
        vocab_size: V, the number of words plus one for the CTC blank (index 0).
        modality: which streams the model reads; the absent one is omitted.
        alpha_image, alpha_spec: AkidaNet width multipliers.  The spectrogram
            encoder defaults to 0.25 like the image encoder: at 0.125 its first
            layers hold 4 and 8 filters and CTC training on clean speech stalled
            (loss 2.46 after 200 steps against 2.27 at 0.25 and 2.04 for a plain
            5-layer CNN, same data and schedule; notes of issue 3).
        alpha_video: temporal encoder width multiplier; ``video_dim`` its D.
        audio_dim: spectrogram embedding size.
        head_hidden: hidden layer sizes of the head ((256,) NAVIR, (512, 256) GRID).

    ``forward(frames, frame_index, spec)``:
        frames: (F, 1, H, W) uint8 values, every frame of the batch once.
        frame_index: (N, W) long, the frames of each window (indices into
            ``frames``; edge windows repeat the edge frames).
        spec: (N, 1, n_mels, A) uint8 values, each window's spectrogram.
    Returns (N, V) logits, one row per window.
    """

    def __init__(self, vocab_size: int, modality: Modality = "av", *, alpha_image: float = 0.25,
                 alpha_spec: float = 0.25, alpha_video: float = 0.5, video_dim: int = 128, audio_dim: int = 512,
                 head_hidden: Sequence[int] = (256,)):
        super().__init__()
        if modality not in MODALITIES:
            raise ValueError(f"modality must be one of {MODALITIES}, got {modality!r}")
        self.modality = modality
        self.vocab_size = vocab_size
        self.config = dict(vocab_size=vocab_size, modality=modality, alpha_image=alpha_image, alpha_spec=alpha_spec,
                           alpha_video=alpha_video, video_dim=video_dim, audio_dim=audio_dim,
                           head_hidden=list(head_hidden))
        in_dim = 0
        self.image_encoder = self.video_encoder = self.spec_encoder = None
        if modality in ("video", "av"):
            self.image_encoder = ImageEncoder(alpha_image)
            self.video_encoder = TemporalVideoEncoder(self.image_encoder.dim, alpha_video, video_dim)
            in_dim += video_dim
        if modality in ("audio", "av"):
            self.spec_encoder = SpectrogramEncoder(alpha_spec, audio_dim)
            in_dim += audio_dim
        self.head = PredictorHead(in_dim, vocab_size, head_hidden)

    @classmethod
    def from_config(cls, config: dict) -> NavirAVSR:
        """Rebuild from :attr:`config` (a plain dict, safe to store as JSON beside the weights)."""
        c = dict(config)
        return cls(c.pop("vocab_size"), c.pop("modality"), **c)

    @torch.no_grad()
    def predict(self, clip: ClipFeatures) -> np.ndarray:
        """(windows, V) float logits of one clip, in eval mode (restores the previous mode)."""
        was = self.training
        self.eval()
        try:
            x, _ = collate([clip])
            if not self.uses_video:
                x.pop("frames", None), x.pop("frame_index", None)
            if not self.uses_audio:
                x.pop("spec", None)
            return self(**x).numpy()
        finally:
            self.train(was)

    @property
    def uses_video(self) -> bool:
        return self.image_encoder is not None

    @property
    def uses_audio(self) -> bool:
        return self.spec_encoder is not None

    @torch.no_grad()
    def run_part(self, part: str, x: np.ndarray) -> np.ndarray:
        """One part of the flow (:data:`navir_avsr.model.nn.integer.PARTS`) on numpy input, in eval mode.

        The layouts of :func:`navir_avsr.model.nn.integer.run_parts`: ``image`` (F, 1, H, W) uint8
        -> (F, D); ``video`` (N, D, W, 1) gathered frame embeddings -> (N, Dv); ``spec``
        (N, 1, n_mels, A) uint8 -> (N, Da); ``head`` (N, Dv + Da) -> (N, V) logits. So a caller
        can run the windows of a clip a few at a time (streaming) and the head once.
        """
        was = self.training
        self.eval()
        try:
            t = torch.from_numpy(np.ascontiguousarray(x))
            if part == "image":
                out = self.image_encoder(t.float())
            elif part == "video":
                out = self.video_encoder(t.float()[..., 0].transpose(1, 2))
            elif part == "spec":
                out = self.spec_encoder(t.float())
            elif part == "head":
                out = self.head(t.float())
            else:
                raise ValueError(f"unknown part {part!r}")
            return out.numpy()
        finally:
            self.train(was)

    def encode_frames(self, frames: torch.Tensor) -> torch.Tensor:
        """(F, 1, H, W) -> (F, 128): run the image encoder once per frame."""
        return self.image_encoder(frames)

    def forward(self, frames: torch.Tensor | None = None, frame_index: torch.Tensor | None = None,
                spec: torch.Tensor | None = None) -> torch.Tensor:
        parts = []
        if self.uses_video:
            if frames is None or frame_index is None:
                raise ValueError(f"a {self.modality!r} model needs frames and frame_index")
            emb = self.encode_frames(frames)
            parts.append(self.video_encoder(emb[frame_index]))
        if self.uses_audio:
            if spec is None:
                raise ValueError(f"a {self.modality!r} model needs spectrogram windows")
            parts.append(self.spec_encoder(spec))
        if self.uses_video and self.uses_audio and parts[0].shape[0] != parts[1].shape[0]:
            raise ValueError(f"{parts[0].shape[0]} video windows but {parts[1].shape[0]} audio windows")
        x = parts[0] if len(parts) == 1 else torch.cat(parts, dim=1)
        return self.head(x)


def collate(clips: Sequence[ClipFeatures]) -> tuple[dict[str, torch.Tensor], list[int]]:
    """Model inputs for a batch of clips, and the number of windows of each.

    Frames of all clips are concatenated once (the image encoder runs once per
    frame) and each clip's ``frame_index`` is offset into that stack; the rows
    of the logits follow the clips in order.
    """
    frames, index, specs, counts = [], [], [], []
    offset = 0
    for c in clips:
        counts.append(c.n_windows)
        if c.frames is not None:
            frames.append(torch.from_numpy(c.frames).unsqueeze(1))
            index.append(torch.from_numpy(c.frame_index) + offset)
            offset += c.frames.shape[0]
        if c.spec_windows is not None:
            specs.append(torch.from_numpy(c.spec_windows).unsqueeze(1))
    out: dict[str, torch.Tensor] = {}
    if frames:
        out["frames"] = torch.cat(frames).float()
        out["frame_index"] = torch.cat(index)
    if specs:
        out["spec"] = torch.cat(specs).float()
    return out, counts


def model_inputs(model: NavirAVSR, feats: Sequence[ClipFeatures]) -> tuple[dict[str, torch.Tensor], list[int]]:
    """:func:`collate` the clips and keep only the streams ``model`` reads."""
    x, counts = collate(list(feats))
    if not model.uses_video:
        x.pop("frames", None), x.pop("frame_index", None)
    if not model.uses_audio:
        x.pop("spec", None)
    return x, counts
