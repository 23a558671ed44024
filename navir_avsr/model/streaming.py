"""Decoding while the operator speaks: a clip's windows computed as its audio and lip frames arrive.

A :class:`StreamingDecode` takes a recording in chunks (:meth:`~StreamingDecode.push`) and, after
each, runs the encoders on every window whose input is final: a window that lies inside what has
arrived, away from the edge that the rest of the recording will move. When the recording ends
(:meth:`~StreamingDecode.finish`), only the last few windows, the head and the beam search are
left, so the wait after the end of speech does not grow with the encoders' size or the command's
length.

Exactness. With a model whose features stream (:attr:`navir_avsr.model.features.FeatureConfig.
streams`: both streams normalised ``sliding``), a window's uint8 input computed from a prefix of
the recording is the one the whole recording gives (the contract of
:func:`~navir_avsr.model.features.sliding_normalise`; the log-mel's floor is fixed, and a
spectrogram bin is only taken once its whole STFT frame has arrived). :meth:`finish` checks this
anyway: it computes the whole clip's features, compares every window computed early with its
final input, and recomputes any that differ. On the integer path the logits are then exactly
those of :meth:`Recognizer.logits` on the whole clip; on torch they agree to float rounding (a
kernel may sum a batch of 2 windows in another order than a batch of 25). A model whose features
do not stream (``clip`` or ``band`` normalisation) computes nothing early, and :meth:`finish`
decodes the whole clip as :meth:`Recognizer.recognize` would.
"""

from __future__ import annotations

import numpy as np

from .features import (
    FeatureError,
    audio_windows,
    log_mel,
    normalise_frames,
    spec_to_uint8,
    window_frames,
    window_starts,
)
from .recognizer import Recognition, RecognitionError, Recognizer

__all__ = ["StreamingDecode"]


class StreamingDecode:
    """One recording decoded incrementally by ``recognizer`` (see the module docstring).

    Args:
        recognizer: the model and decoder (any backend).
        use: a fusion model's one head to decode with (:meth:`Recognizer.combine`); None, the mixture.

    Audio is mono float at the model's sample rate (16 kHz); lip frames are (H, W) crops at
    the model's frame rate (25 fps), any size, as :meth:`Recognizer.recognize` takes them.

    Attributes:
        early_windows: windows whose encoders ran before :meth:`finish` (for reports and tests).
        late_windows: windows :meth:`finish` had to compute, the ones a person waits for.
    """

    def __init__(self, recognizer: Recognizer, use: str | None = None):
        self.rec = recognizer
        self.use = use
        self.cfg = recognizer.features
        self._audio: list[np.ndarray] = []
        self._n_audio = 0
        self._frames: list[np.ndarray] = []
        self._emb: dict[str, dict[int, tuple[np.ndarray, np.ndarray]]] = {"image": {}, "video": {}, "spec": {}}
        self.early_windows = 0
        self.late_windows = 0
        self._done = False

    # -- input -----------------------------------------------------------------------
    def push(self, audio: np.ndarray | None = None, frames: np.ndarray | None = None) -> int:
        """Add a chunk of audio samples and/or lip frames; run the windows now final. Returns how many ran.

        Raises:
            RecognitionError: after :meth:`finish`, or a chunk of the wrong shape.
        """
        if self._done:
            raise RecognitionError("this recording is finished; start a new StreamingDecode")
        if audio is not None:
            a = np.asarray(audio, dtype=np.float32).reshape(-1)
            self._audio.append(a)
            self._n_audio += a.size
        if frames is not None:
            f = np.asarray(frames)
            if f.ndim == 2:
                f = f[None]
            if f.ndim not in (3, 4):
                raise RecognitionError(f"lip frames must be (H, W) or (T, H, W[, C]), got shape {f.shape}")
            self._frames.extend(f)
        if not self.cfg.streams:
            return 0
        return self._run_final_windows()

    def update(self, audio: np.ndarray | None = None, frames: np.ndarray | None = None) -> int:
        """Replace what has arrived by ``audio`` / ``frames`` (the whole recording so far, from the same start)
        and run the windows now final; for a caller whose own buffers are the record (a live timeline, where a
        late frame may fill an earlier gap). Returns how many windows ran.
        """
        if self._done:
            raise RecognitionError("this recording is finished; start a new StreamingDecode")
        self._audio, self._n_audio, self._frames = [], 0, []
        return self.push(audio, frames)

    # -- the windows ready now ---------------------------------------------------------
    def _prefix_inputs(self) -> tuple[np.ndarray | None, np.ndarray | None, int, int]:
        """Normalised streams of what has arrived, and how many spectrogram bins / frames of them are final."""
        cfg = self.cfg
        spec = vid = None
        safe_bins = safe_frames = 0
        if self.rec.needs_audio and self._n_audio:
            audio = np.concatenate(self._audio)
            # bin j's STFT frame ends at sample j*hop + (win + hop)/2: past the audio, it sees padding
            safe_bins = max((audio.size - (cfg.win + cfg.hop) // 2) // cfg.hop + 1, 0)
            if safe_bins >= cfg.norm_lead * cfg.bins_per_frame:
                try:
                    spec = spec_to_uint8(log_mel(audio, cfg.sample_rate, cfg), cfg)
                except FeatureError:  # silent so far: nothing to compute yet
                    spec, safe_bins = None, 0
            else:
                safe_bins = 0
        if self.rec.needs_video and len(self._frames) >= cfg.norm_lead:
            vid = normalise_frames(np.stack(self._frames), cfg)
            safe_frames = vid.shape[0]
        return spec, vid, safe_bins, safe_frames

    def _run_final_windows(self) -> int:
        spec, vid, safe_bins, safe_frames = self._prefix_inputs()
        cfg = self.cfg
        # the last window whose every frame and bin has arrived and is final
        n = max(safe_frames, safe_bins) // cfg.video_step + 1
        start, bin_start = window_starts(np.arange(n), cfg)
        ok = np.ones(n, bool)
        if self.rec.needs_video:
            ok &= start + cfg.video_window <= safe_frames
        if self.rec.needs_audio:
            ok &= bin_start + cfg.audio_window <= safe_bins
        ready = int(np.argmin(ok)) if not ok.all() else n  # windows 0 .. ready-1
        todo = [k for k in range(ready) if k not in self._window_cache()]
        if not todo:
            return 0
        self._compute(todo, spec, vid)
        self.early_windows += len(todo)
        return len(todo)

    def _window_cache(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        return self._emb["video"] if self.rec.needs_video else self._emb["spec"]

    def _compute(self, windows: list[int], spec: np.ndarray | None, vid: np.ndarray | None) -> None:
        """Run the encoders on ``windows`` (indices of the final layout) from normalised streams."""
        cfg = self.cfg
        start, bin_start = window_starts(np.asarray(windows), cfg)
        if vid is not None:
            index = window_frames(start, vid.shape[0], cfg)
            # a frame whose value changed (a late camera frame filled a gap) is embedded again
            need = [f for f in np.unique(index).tolist() if not _same(self._emb["image"].get(f), vid[f])]
            if need:
                out = self.rec.run_part("image", vid[need][:, None])
                for f, e in zip(need, out):
                    self._emb["image"][f] = (vid[f], e)
            gathered = np.stack([np.stack([self._emb["image"][f][1] for f in row]) for row in index.tolist()])
            out = self.rec.run_part("video", gathered.transpose(0, 2, 1)[..., None])
            for w, row, e in zip(windows, index, out):
                self._emb["video"][w] = (vid[row], e)
        if spec is not None:
            inputs = audio_windows(spec, bin_start, cfg.audio_window)  # (N, n_mels, A)
            out = self.rec.run_part("spec", inputs[:, None])
            for w, x, e in zip(windows, inputs, out):
                self._emb["spec"][w] = (x, e)

    # -- the end -------------------------------------------------------------------------
    def decode(self, audio: np.ndarray | None = None, frames: np.ndarray | None = None,
               use: str | None = None) -> Recognition:
        """The decode of a clip that starts where the recording does, as :meth:`Recognizer.recognize` gives it.

        ``audio`` / ``frames``: the clip (None: everything pushed), e.g. the recording cut at the end
        of speech plus a margin. Windows computed earlier are reused where their input is the clip's
        own; the others are computed now (:attr:`late_windows`) and kept. May be called again, for
        another cut of the same recording. ``use``: a fusion model's one head (default: the one given
        at construction).

        Raises:
            RecognitionError: as :meth:`Recognizer.recognize` (nothing to decode, silent, mismatched streams).
        """
        if self._done:
            raise RecognitionError("this recording is already finished")
        use = self.use if use is None else use
        if audio is None and frames is None:
            audio = np.concatenate(self._audio) if self._audio else None
            frames = np.stack(self._frames) if self._frames else None
        if not self.cfg.streams:
            return self.rec.recognize(audio, self.cfg.sample_rate, frames, use)
        feats = self.rec.features_of(audio, self.cfg.sample_rate, frames)
        n = feats.n_windows
        stale = []
        for w in range(n):
            if self.rec.needs_video and not _same(self._emb["video"].get(w), feats.frames[feats.frame_index[w]]):
                stale.append(w)
            elif self.rec.needs_audio and not _same(self._emb["spec"].get(w), feats.spec_windows[w]):
                stale.append(w)
        if stale:
            self._compute(stale, feats.spec, feats.frames)  # re-embeds the frames whose value changed too
        self.late_windows = len(stale)
        parts = []
        if self.rec.needs_video:
            parts.append(np.stack([self._emb["video"][w][1] for w in range(n)]))
        if self.rec.needs_audio:
            parts.append(np.stack([self._emb["spec"][w][1] for w in range(n)]))
        out = self.rec.run_part("head", parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1))
        return self.rec.decode(self.rec.combine(out, use))

    def finish(self, use: str | None = None) -> Recognition:
        """:meth:`decode` everything pushed, and end the recording (no more :meth:`push`).

        Raises:
            RecognitionError: as :meth:`decode`, or the recording already finished.
        """
        result = self.decode(use=use)
        self._done = True
        return result


def _same(cached: tuple[np.ndarray, np.ndarray] | None, final: np.ndarray) -> bool:
    return cached is not None and cached[0].shape == final.shape and np.array_equal(cached[0], final)

