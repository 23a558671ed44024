"""StreamingDecode: windows computed as a recording arrives give the batch decode, and leave little for the end."""

from __future__ import annotations

import numpy as np
import pytest

from navir_avsr.model.features import FeatureConfig
from navir_avsr.model.recognizer import RecognitionError, Recognizer
from navir_avsr.model.streaming import StreamingDecode
from tests.avsr_helpers import lips, speechlike, tiny_model_file

SLIDING = FeatureConfig(spec_norm="sliding", frame_norm="sliding")
SR = 16000


def _sliding(tmp_path, modality: str, backend: str = "torch") -> Recognizer:
    """A tiny model of ``modality`` with streaming features; with ``backend="integer"`` quantized first."""
    from navir_avsr.model.modelio import build_model, load_model_file, save_model_file
    from navir_avsr.model.nn.navir import model_inputs
    from navir_avsr.model.nn.quant import prepare_qat

    path = tiny_model_file(tmp_path / f"{modality}.pt", modality)
    blob = load_model_file(path)
    config = {**blob["config"], "features": SLIDING.to_dict()}
    m = build_model(blob)
    import torch

    with torch.no_grad():  # a random net's activations are small beside BatchNorm's default variance of 1, and
        for mod in m.modules():  # its embeddings would barely depend on the input: scale them up
            if isinstance(mod, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)):
                mod.running_var.fill_(1e-2)
    if backend == "integer":
        f = Recognizer.load(path).features_of(speechlike(), SR, lips())
        prepare_qat(m, [model_inputs(m, [f])[0]])
        config["quant"] = "hybrid"
    return Recognizer.load(save_model_file(tmp_path / f"{modality}-{backend}.pt", m, config), backend=backend)


def _stream(rec, audio, frames, chunk_s, rng=None):
    s = StreamingDecode(rec)
    t = 0.0
    n = len(frames) / 25 if frames is not None else len(audio) / SR
    while t < n:
        step = chunk_s if rng is None else float(rng.uniform(0.02, 2 * chunk_s))
        a0, a1 = int(round(t * SR)), int(round(min(t + step, n) * SR))
        f0, f1 = int(round(t * 25)), int(round(min(t + step, n) * 25))
        s.push(audio[a0:a1] if audio is not None and rec.needs_audio else None,
               frames[f0:f1] if frames is not None and rec.needs_video and f1 > f0 else None)
        t += step
    return s, s.finish()


@pytest.mark.parametrize("backend", ["integer", "torch"])
@pytest.mark.parametrize("modality", ["av", "audio", "video"])
def test_a_streamed_decode_equals_the_batch_decode(tmp_path, modality, backend):
    """Exactly on the integer path; to float rounding on torch (kernels sum small batches in another order)."""
    rec = _sliding(tmp_path, modality, backend)
    audio, frames = speechlike(3.0, seed=1), lips(3.0, seed=1)
    whole = rec.logits(audio, SR, frames)
    for rng in (None, np.random.default_rng(0)):
        s, got = _stream(rec, audio, frames, 0.1, rng)
        assert s.early_windows > 0 and s.late_windows <= 6  # the end waits for a handful of windows only
        assert s.early_windows + s.late_windows == whole.shape[0]
        want = rec.decode(whole)
        if backend == "integer":
            assert got == want
        else:
            assert got.sentence == want.sentence and got.score == pytest.approx(want.score, rel=1e-4, abs=1e-3)


def test_what_the_end_waits_for_does_not_grow_with_the_recording(tmp_path):
    rec = _sliding(tmp_path, "av")
    late = []
    for seconds in (2.0, 4.0, 7.0):
        s, _ = _stream(rec, speechlike(seconds, seed=2), lips(seconds, seed=2), 0.1)
        late.append(s.late_windows)
    assert max(late) <= 6 and max(late) - min(late) <= 1  # the clip's length mod the window step moves it by one


def test_a_model_that_does_not_stream_decodes_at_the_end_as_the_batch_does(tmp_path):
    rec = Recognizer.load(tiny_model_file(tmp_path / "m.pt", "av"))
    assert not rec.features.streams
    audio, frames = speechlike(2.0), lips(2.0)
    s, got = _stream(rec, audio, frames, 0.2)
    assert s.early_windows == 0
    assert got.sentence == rec.recognize(audio, SR, frames).sentence


def test_finish_twice_or_push_after_finish_is_refused(tmp_path):
    rec = Recognizer.load(tiny_model_file(tmp_path / "m.pt", "audio"))
    s = StreamingDecode(rec)
    s.push(speechlike(1.5))
    s.finish()
    with pytest.raises(RecognitionError):
        s.finish()
    with pytest.raises(RecognitionError):
        s.push(speechlike(0.1))
    with pytest.raises(RecognitionError):
        StreamingDecode(rec).finish()  # nothing pushed


def test_a_late_frame_that_fills_a_gap_is_embedded_again(tmp_path):
    """update() with an earlier frame changed (the live timeline filled a gap): the result is the whole clip's."""
    rec = _sliding(tmp_path, "video", "torch")
    frames = lips(3.0, seed=4)
    s = StreamingDecode(rec)
    held = frames.copy()
    held[20:24] = 0  # a gap, filled until the real frames arrive
    s.update(None, held[:40])
    s.update(None, frames[:60])  # the real frames 20-23 are in now
    got, want = s.decode(None, frames), rec.decode(rec.logits(None, SR, frames))
    assert got.sentence == want.sentence and got.score == pytest.approx(want.score, rel=1e-5, abs=1e-4)
    emb = rec.run_part("image", rec.features_of(None, SR, frames).frames[:, None])
    assert emb.std(axis=0).mean() > 0.01  # the embeddings depend on the frames: the check above can fail
