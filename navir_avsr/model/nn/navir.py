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

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Literal

import numpy as np
import torch
import torch.nn.functional as F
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
    "FusionHead",
    "FUSION_HEADS",
    "fuse",
    "stream_weights",
    "collate",
    "model_inputs",
    "model_streams",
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


#: What a fusion head's outputs hold, in order: the fused head's V logits, the audio-only head's,
#: the video-only head's, then the reliability gate's 3 (one per head, same order).
FUSION_HEADS: tuple[str, ...] = ("av", "audio", "video")


class FusionHead(nn.Module):
    """A fused head beside an audio-only and a video-only head, and a gate that weighs them per window.

    Two dense layers, as :class:`PredictorHead`, so the chip runs it as one sequence of two
    FullyConnected layers; the heads are blocks of those layers whose other weights are held
    at zero (masked at initialisation and in every gradient, so no optimiser step moves them):

    - layer 1, (Dv + Da) -> 3H + G: hidden units 0..H-1 (fused) read both embeddings, H..2H-1
      (audio) only the audio one, 2H..3H-1 (video) only the video one, the last G (gate) both;
    - layer 2, 3H + G -> 3V + 3: each head's V logits read its own hidden units, the gate's 3
      logits the gate's.

    :func:`fuse` turns the output into log-probabilities: the gate's softmax weighs each head's
    posterior in every window (a mixture), so a window whose lips are gone can lean on the
    audio head, and one whose audio is drowned on the lips. The heads are trained by their own
    CTC losses as well as the mixture's (:func:`navir_avsr.training.trainer.fusion_ctc_loss`).

    Input (N, Dv + Da) with the video embedding first (as :class:`NavirAVSR` concatenates);
    output (N, 3V + 3) (:data:`FUSION_HEADS`).
    """

    def __init__(self, video_dim: int, audio_dim: int, vocab_size: int, hidden: int = 256, gate_hidden: int = 32):
        super().__init__()
        H, G, V = hidden, gate_hidden, vocab_size
        self.vocab_size, self.hidden = V, H
        first, second = AkidaDense(video_dim + audio_dim, 3 * H + G, act="relu6"), AkidaDense(3 * H + G, 3 * V + 3,
                                                                                                act="none")
        self.layers = nn.Sequential(first, second)
        m1 = torch.zeros(3 * H + G, video_dim + audio_dim)
        m1[:H] = 1
        m1[H:2 * H, video_dim:] = 1
        m1[2 * H:3 * H, :video_dim] = 1
        m1[3 * H:] = 1
        m2 = torch.zeros(3 * V + 3, 3 * H + G)
        for i in range(3):
            m2[i * V:(i + 1) * V, i * H:(i + 1) * H] = 1
        m2[3 * V:, 3 * H:] = 1
        self.register_buffer("mask1", m1, persistent=False)
        self.register_buffer("mask2", m2, persistent=False)
        for layer, mask in ((first, m1), (second, m2)):
            with torch.no_grad():
                layer.fc.weight.mul_(mask)
            layer.fc.weight.register_hook(lambda g, m=mask: g * m)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layers(x)


def fuse(out: torch.Tensor | np.ndarray, vocab_size: int, use: str | None = None) -> torch.Tensor | np.ndarray:
    """A :class:`FusionHead`'s (N, 3V + 3) output -> (N, V) log-probabilities (numpy in, numpy out).

    ``use`` None: the gate's mixture, ``log sum_i softmax(gate)_i softmax(head_i)``; ``av``,
    ``audio`` or ``video``: that head alone (e.g. ``audio`` when the camera sees no face).

    Raises:
        ValueError: ``use`` not one of :data:`FUSION_HEADS`, or an output of the wrong width.
    """
    as_numpy = isinstance(out, np.ndarray)
    t = torch.from_numpy(out) if as_numpy else out
    V = vocab_size
    if t.shape[-1] != 3 * V + 3:
        raise ValueError(f"a fusion head gives 3V + 3 = {3 * V + 3} outputs per window, got {t.shape[-1]}")
    heads = torch.stack([F.log_softmax(t[:, i * V:(i + 1) * V], dim=-1) for i in range(3)])  # (3, N, V)
    if use is not None:
        if use not in FUSION_HEADS:
            raise ValueError(f"use must be one of {FUSION_HEADS} or None, got {use!r}")
        r = heads[FUSION_HEADS.index(use)]
    else:
        w = F.log_softmax(t[:, 3 * V:], dim=-1).T  # (3, N)
        r = torch.logsumexp(heads + w[:, :, None], dim=0)
    return r.numpy() if as_numpy else r


def stream_weights(out: np.ndarray, vocab_size: int) -> np.ndarray:
    """(N, 3) the gate's weight of each head (:data:`FUSION_HEADS`) in each window, rows summing to 1."""
    g = np.asarray(out, dtype=np.float64)[:, 3 * vocab_size:]
    g = np.exp(g - g.max(axis=1, keepdims=True))
    return g / g.sum(axis=1, keepdims=True)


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
        fusion: ``av`` only: a :class:`FusionHead` (fused, audio-only and video-only heads and a
            gate weighing them per window) instead of one head over the concatenation; its
            ``head_hidden`` is one size, each head's.
        filler: the last of the V logits is the filler token (words outside the grammar,
            :class:`navir_avsr.model.decode.Vocab`); recorded in :attr:`config`.

    ``forward(frames, frame_index, spec)``:
        frames: (F, 1, H, W) uint8 values, every frame of the batch once.
        frame_index: (N, W) long, the frames of each window (indices into
            ``frames``; edge windows repeat the edge frames).
        spec: (N, 1, n_mels, A) uint8 values, each window's spectrogram.
    Returns (N, V) logits, one row per window; a fusion model (N, 3V + 3), which :meth:`log_probs`
    turns into (N, V).
    """

    def __init__(self, vocab_size: int, modality: Modality = "av", *, alpha_image: float = 0.25,
                 alpha_spec: float = 0.25, alpha_video: float = 0.5, video_dim: int = 128, audio_dim: int = 512,
                 head_hidden: Sequence[int] = (256,), fusion: bool = False, filler: bool = False):
        super().__init__()
        if modality not in MODALITIES:
            raise ValueError(f"modality must be one of {MODALITIES}, got {modality!r}")
        if fusion and (modality != "av" or len(head_hidden) != 1):
            raise ValueError("fusion=True is an av model's head with one hidden size per head")
        self.modality = modality
        self.vocab_size = vocab_size
        self.fused = bool(fusion)
        self.config = dict(vocab_size=vocab_size, modality=modality, alpha_image=alpha_image, alpha_spec=alpha_spec,
                           alpha_video=alpha_video, video_dim=video_dim, audio_dim=audio_dim,
                           head_hidden=list(head_hidden))
        if fusion:
            self.config["fusion"] = True  # absent from older files, which then load as before
        if filler:
            self.config["filler"] = True  # the last of the V logits is the filler (decode.Vocab)
        in_dim = 0
        self.image_encoder = self.video_encoder = self.spec_encoder = None
        if modality in ("video", "av"):
            self.image_encoder = ImageEncoder(alpha_image)
            self.video_encoder = TemporalVideoEncoder(self.image_encoder.dim, alpha_video, video_dim)
            in_dim += video_dim
        if modality in ("audio", "av"):
            self.spec_encoder = SpectrogramEncoder(alpha_spec, audio_dim)
            in_dim += audio_dim
        self.head = (FusionHead(video_dim, audio_dim, vocab_size, head_hidden[0]) if fusion
                     else PredictorHead(in_dim, vocab_size, head_hidden))

    @classmethod
    def from_config(cls, config: dict) -> NavirAVSR:
        """Rebuild from :attr:`config` (a plain dict, safe to store as JSON beside the weights)."""
        c = dict(config)
        return cls(c.pop("vocab_size"), c.pop("modality"), **c)

    @torch.no_grad()
    def predict(self, clip: ClipFeatures) -> np.ndarray:
        """The clip's :meth:`forward` output, (windows, V) logits (a fusion model: (windows, 3V + 3)), in eval mode."""
        was = self.training
        self.eval()
        try:
            x, _ = model_inputs(self, [clip])
            return self(**x).numpy()
        finally:
            self.train(was)

    def log_probs(self, out: torch.Tensor | np.ndarray, use: str | None = None) -> torch.Tensor | np.ndarray:
        """(N, V) log-probabilities from :meth:`forward`'s output: :func:`fuse` for a fusion head, else a log-softmax.

        ``use`` names one head of a fusion model (:func:`fuse`); other models refuse it.
        """
        if self.fused:
            return fuse(out, self.vocab_size, use)
        if use is not None:
            raise ValueError(f"this {self.modality!r} model has one head; use={use!r} needs a fusion model")
        t = torch.from_numpy(out) if isinstance(out, np.ndarray) else out
        r = F.log_softmax(t, dim=-1)
        return r.numpy() if isinstance(out, np.ndarray) else r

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
    return model_streams(model, x), counts


def model_streams(model: NavirAVSR, x: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The entries of collated inputs ``x`` (:func:`collate`) that ``model`` reads: its streams' only."""
    reads = (("frames", "frame_index") if model.uses_video else ()) + (("spec",) if model.uses_audio else ())
    return {k: v for k, v in x.items() if k in reads}
