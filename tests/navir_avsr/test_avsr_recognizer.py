"""Recognizer: safe loading (foreign and corrupt files refused), input checks, the DecodeCommand callable."""

import pickle

import numpy as np
import pytest
import torch

from navir_avsr.lang.grammar import SENTENCES
from navir_avsr.model.modelio import ModelFileError, load_model_file
from navir_avsr.model.recognizer import RecognitionError, Recognizer
from tests.avsr_helpers import lips, speechlike, tiny_model_file


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("models")
    return {m: tiny_model_file(d / f"{m}.pt", m) for m in ("av", "audio", "video")}


@pytest.fixture(scope="module")
def av(files):
    return Recognizer.load(files["av"])


def test_recognizes_a_grammatical_sentence(av):
    r = av.recognize(speechlike(), 16000, lips())
    assert r.sentence in SENTENCES and r.command is not None
    assert r.n_windows == 13 and r.modality == "av" and np.isfinite(r.score)
    assert isinstance(r.reliable, bool) and set(r.to_dict()) >= {"sentence", "command", "score", "reliable"}
    assert av(speechlike(), lips()) == r.sentence  # the (audio, frames) -> sentence callable


def test_wrong_sample_rate_is_resampled(av):
    a16 = speechlike(sr=16000)
    a8 = a16[::2].copy()
    r = av.recognize(a8, 8000, lips())
    assert r.n_windows == av.recognize(a16, 16000, lips()).n_windows


def test_wrong_frame_size_and_colour_are_converted(av):
    big = np.repeat(lips(size=(60, 120))[..., None], 3, axis=-1)
    assert av.recognize(speechlike(), 16000, big).sentence in SENTENCES


@pytest.mark.parametrize("audio, match", [
    (np.zeros(24000, np.float32), "silent"),
    (np.array([], np.float32), "empty"),
    (np.full(24000, np.nan, np.float32), "NaN"),
])
def test_bad_audio_is_refused(av, audio, match):
    with pytest.raises(RecognitionError, match=match):
        av.recognize(audio, 16000, lips())


def test_bad_frames_and_rates_are_refused(av):
    f = lips().astype(np.float32)
    f[3, 2, 2] = np.nan
    with pytest.raises(RecognitionError, match="NaN"):
        av.recognize(speechlike(), 16000, f)
    with pytest.raises(RecognitionError, match="shape"):
        av.recognize(speechlike(), 16000, np.zeros((5, 5), np.uint8))
    with pytest.raises(RecognitionError, match="sample_rate"):
        av.recognize(speechlike(), 0, lips())
    with pytest.raises(RecognitionError, match="same clip"):  # 1.5 s of audio against 3 s of lips
        av.recognize(speechlike(1.5), 16000, lips(3.0))


def test_input_longer_than_a_command_is_refused(files, av, monkeypatch):
    from navir_avsr.media.spec import MAX_CLIP_SECONDS
    from navir_avsr.model import features, recognizer

    limit = recognizer.MAX_RECOGNIZE_SECONDS
    assert MAX_CLIP_SECONDS < limit <= 10 * MAX_CLIP_SECONDS
    audio = Recognizer.load(files["audio"])
    calls = []
    monkeypatch.setattr(features, "extract", lambda *a, **k: calls.append(a) or [][0])  # must not be reached
    ten_minutes = np.tile(speechlike(), 400)
    with pytest.raises(RecognitionError, match=r"audio lasts 600\.0 s.*MAX_RECOGNIZE_SECONDS") as err:
        audio.recognize(ten_minutes, 16000)
    assert f"{limit:g} s" in str(err.value)
    with pytest.raises(RecognitionError, match="audio lasts"):  # the same limit at another rate
        audio.recognize(ten_minutes[: int(8000 * (limit + 1))], 8000)
    with pytest.raises(RecognitionError, match=r"lip frames last .*MAX_RECOGNIZE_SECONDS"):
        Recognizer.load(files["video"]).recognize(frames=np.tile(lips(), (30, 1, 1)))
    assert calls == []
    monkeypatch.undo()
    # At the limit itself a clip is still decoded.
    at_limit = np.tile(speechlike(), int(limit / 1.5) + 1)[: int(16000 * limit)]
    assert audio.recognize(at_limit, 16000).sentence in SENTENCES


def test_missing_streams(files, av):
    with pytest.raises(RecognitionError, match="needs lip frames"):
        av.recognize(speechlike(), 16000, None)
    with pytest.raises(RecognitionError, match="needs audio"):
        av.recognize(None, 16000, lips())
    audio = Recognizer.load(files["audio"])
    video = Recognizer.load(files["video"])
    assert audio.recognize(speechlike(), 16000).sentence in SENTENCES  # frames may be absent
    assert video.recognize(frames=lips()).sentence in SENTENCES  # audio may be absent
    assert video.recognize(np.zeros(100, np.float32), 16000, lips()).sentence in SENTENCES  # unused stream ignored
    with pytest.raises(RecognitionError, match="needs audio"):
        audio.recognize(frames=lips())


def test_foreign_and_corrupt_files_are_refused(tmp_path, files):
    plain = tmp_path / "plain.pt"
    torch.save({"weights": torch.zeros(3)}, plain)
    with pytest.raises(ModelFileError, match="not a navir model"):
        Recognizer.load(plain)
    text = tmp_path / "notes.pt"
    text.write_text("hello")
    with pytest.raises(ModelFileError, match="not a readable"):
        Recognizer.load(text)
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(files["av"].read_bytes()[:5000])
    with pytest.raises(ModelFileError, match="not a readable"):
        Recognizer.load(trunc)


class _Boom:
    def __reduce__(self):
        return (print, ("pickled code ran",))


def test_pickled_code_is_never_executed(tmp_path, capsys):
    evil = tmp_path / "evil.pt"
    torch.save({"format": "navir-avsr-model", "payload": _Boom()}, evil, pickle_module=pickle)
    with pytest.raises(ModelFileError):
        load_model_file(evil)
    assert "pickled code ran" not in capsys.readouterr().out


def test_weights_that_do_not_fit_the_config_are_refused(tmp_path, files):
    blob = load_model_file(files["av"])
    blob["config"]["model"]["audio_dim"] = 32
    bad = tmp_path / "bad.pt"
    torch.save(blob, bad)
    with pytest.raises(ModelFileError, match="do not match"):
        Recognizer.load(bad)
    blob = load_model_file(files["av"])
    k = next(k for k, v in blob["state_dict"].items() if v.is_floating_point())
    blob["state_dict"][k][...] = float("nan")
    torch.save(blob, bad)
    with pytest.raises(ModelFileError, match="NaN"):
        Recognizer.load(bad)


def test_unknown_names_and_missing_paths(tmp_path):
    with pytest.raises(ModelFileError, match="no model named"):
        Recognizer.load("lidar")
    # A path is a file that is missing, not an unknown name (the GRID recipe's QAT model before it is trained).
    with pytest.raises(ModelFileError, match=r"^runs/grid_av_qat/last.pt: no such model file \(there is no folder"):
        Recognizer.load("runs/grid_av_qat/last.pt")
    with pytest.raises(ModelFileError, match=r"^\S+/nope.pt: no such model file$"):
        Recognizer.load(tmp_path / "nope.pt")
    with pytest.raises(ModelFileError, match="folder"):
        Recognizer.load(tmp_path)


def test_half_precision_files_load(tmp_path, files):
    from navir_avsr.model.modelio import build_model, save_model_file

    m = build_model(load_model_file(files["audio"]))
    blob = load_model_file(files["audio"])
    half = save_model_file(tmp_path / "h.pt", m, blob["config"], half=True)
    assert half.stat().st_size < 0.6 * files["audio"].stat().st_size
    r16, r32 = Recognizer.load(half), Recognizer.load(files["audio"])
    a = speechlike()
    np.testing.assert_allclose(r16.logits(a), r32.logits(a), atol=0.05)


def test_integer_backend_agrees_with_fake_quant(tmp_path, files):
    from navir_avsr.model.modelio import build_model, save_model_file
    from navir_avsr.model.nn.navir import model_inputs
    from navir_avsr.model.nn.quant import prepare_qat

    blob = load_model_file(files["av"])
    m = build_model(blob)
    f = Recognizer.load(files["av"]).features_of(speechlike(), 16000, lips())
    prepare_qat(m, [model_inputs(m, [f])[0]])
    q = save_model_file(tmp_path / "q.pt", m, {**blob["config"], "quant": "hybrid"})
    fq, it = Recognizer.load(q), Recognizer.load(q, backend="integer")
    assert fq.quantized and it.info()["backend"] == "integer"
    a, b = fq.logits(speechlike(), 16000, lips()), it.logits(speechlike(), 16000, lips())
    np.testing.assert_allclose(a, b, atol=1e-3 * max(1.0, float(np.abs(a).max())))
    with pytest.raises(ModelFileError, match="QAT"):
        Recognizer.load(files["av"], backend="integer")
