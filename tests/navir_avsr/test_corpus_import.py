"""``navir corpus import``: raw recordings -> folder corpus; bad clips listed with the reason; nothing half-served."""

import json

import numpy as np
import pytest

from agents.cli import main as navir
from navir_avsr.data import importer
from navir_avsr.data.corpora import CorpusError
from navir_avsr.data.folder import FolderCorpus
from navir_avsr.data.importer import ClipRejected, import_folder
from navir_avsr.data.named import open_corpus
from navir_avsr.lang.grammar import GRID
from tests.corpus_helpers import write_utterance


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    """Two speakers' folders: three good clips and one of each kind of bad clip."""
    root = tmp_path_factory.mktemp("raw") / "session"
    a, b = root / "alice", root / "bob"
    write_utterance(a, "a1", "Grab the mouse.", rate=44100)                      # face video, 44.1 kHz
    write_utterance(a, "a2", "go home", video="lips", fps=30.0, rate=22050)      # lip crop at 30 fps
    write_utterance(b, "b1", "spin the battery clockwise", video=None)            # audio only
    write_utterance(b, "bad_grammar", "make me a sandwich", video=None)
    write_utterance(b, "bad_length", "go home", video="lips", video_seconds=1.5)
    write_utterance(b, "bad_face", "go home", video="blank")
    write_utterance(b, "no_text", None, video=None)
    (b / "bad_audio.wav").write_bytes(b"RIFF\x00\x00not a wave")
    (b / "bad_audio.txt").write_text("go up\n")
    return root


@pytest.fixture(scope="module")
def imported(raw, tmp_path_factory):
    out = tmp_path_factory.mktemp("corpus") / "mine"
    seen = []
    report = import_folder(raw, out, progress=False, on_reject=lambda name, why: seen.append(name))
    return out, report, seen


def test_good_clips_are_imported_and_bad_ones_listed_with_the_reason(imported):
    out, report, seen = imported
    assert report.imported == 3 and report.speakers == ["alice", "bob"]
    reasons = {r["clip"]: r["reason"] for r in report.rejected}
    assert set(reasons) == {"bob/bad_grammar", "bob/bad_length", "bob/bad_face", "bob/no_text", "bob/bad_audio"}
    assert "outside the grammar" in reasons["bob/bad_grammar"] and "'make'" in reasons["bob/bad_grammar"]
    assert "audio lasts 3.00 s but the video 1.5" in reasons["bob/bad_length"]
    assert reasons["bob/bad_face"].startswith("face not found")
    assert "no transcript" in reasons["bob/no_text"]
    assert "bad_audio.wav" in reasons["bob/bad_audio"]
    assert sorted(seen) == sorted(reasons)  # reported as it went
    on_disk = [json.loads(line) for line in (out / "rejected.jsonl").read_text().splitlines()]
    assert {r["clip"] for r in on_disk} == set(reasons)


def test_imported_clips_are_at_the_corpus_rates_with_lips(imported):
    out, _, _ = imported
    corpus = FolderCorpus(out)
    items = {it.clip_id: it for it in corpus.items("all")}
    assert set(items) == {"alice-a1", "alice-a2", "bob-b1"}
    face = corpus.load(items["alice-a1"])
    assert face.sentence == "grab the mouse" and face.speaker == "alice"  # punctuation and case dropped
    assert face.sample_rate == 16000 and face.fps == 25.0 and face.frames.shape == (75, 44, 88)
    assert abs(face.duration - 3.0) < 0.01 and face.meta["lip_crop"] == "haar"
    # The crop holds the drawn mouth: dark interior, opening and closing, so the frames vary a lot.
    assert face.frames.std(axis=0).mean() > 5
    lipcrop = corpus.load(items["alice-a2"])
    assert lipcrop.meta["lip_crop"] == "given" and lipcrop.frames.shape == (75, 44, 88)  # 90 frames at 30 fps -> 75
    audio_only = corpus.load(items["bob-b1"])
    assert audio_only.frames.shape == (0, 44, 88) and not items["bob-b1"].has_video
    assert [it.clip_id for it in FolderCorpus(out, needs_video=True).items("all")] == ["alice-a1", "alice-a2"]


def test_strict_stops_at_the_first_bad_clip_and_serves_nothing(raw, tmp_path):
    with pytest.raises(ClipRejected, match="bob/bad_audio"):
        import_folder(raw, tmp_path / "strict", strict=True, progress=False)
    with pytest.raises(CorpusError, match="no corpus.json"):
        FolderCorpus(tmp_path / "strict")


def test_a_failed_reimport_leaves_no_corpus_behind(raw, tmp_path, monkeypatch):
    out = tmp_path / "again"
    import_folder(raw / "alice", out, progress=False)
    assert len(FolderCorpus(out)) == 2
    real = importer.convert
    calls = []

    def dies_on_second(*a, **kw):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt  # killed mid-import
        return real(*a, **kw)

    monkeypatch.setattr(importer, "convert", dies_on_second)
    with pytest.raises(KeyboardInterrupt):
        import_folder(raw / "alice", out, progress=False)
    with pytest.raises(CorpusError, match="unfinished import"):
        FolderCorpus(out)
    assert not list((out / "clips").glob(".*tmp*"))


def test_out_must_not_hold_something_else(raw, tmp_path):
    other = tmp_path / "thesis"
    other.mkdir()
    (other / "chapter1.tex").write_text("...")
    with pytest.raises(CorpusError, match="not a navir folder corpus"):
        import_folder(raw, other, progress=False)
    assert (other / "chapter1.tex").is_file()


def test_manifest_jsonl_csv_and_export_layouts(tmp_path):
    src = tmp_path / "m"
    write_utterance(src / "media", "x", None, video="lips")
    write_utterance(src / "media", "y", None, video=None)
    (src / "manifest.jsonl").write_text(
        json.dumps({"audio": "media/x.wav", "video": "media/x.mp4", "text": "pick up the mouse", "speaker": "kim"})
        + "\n" + json.dumps({"id": "e1", "files": {"wav": "media/y.wav"}, "sentence": "go home", "speaker": "lee"})
        + "\n")
    report = import_folder(src, tmp_path / "out_jsonl", progress=False)
    assert report.imported == 2 and report.speakers == ["kim", "lee"]
    c = FolderCorpus(tmp_path / "out_jsonl")
    assert {(it.speaker, it.sentence, it.has_video) for it in c.items("all")} == {
        ("kim", "pick up the mouse", True), ("lee", "go home", False)}

    (src / "manifest.jsonl").unlink()
    (src / "manifest.csv").write_text("File,Sentence,Speaker\nmedia/y.wav,Go home!,ann\nmedia/x.wav,fly away,ann\n")
    report = import_folder(src, tmp_path / "out_csv", progress=False)
    assert report.imported == 1 and report.rejected[0]["clip"] == "media/x"
    assert FolderCorpus(tmp_path / "out_csv").items("all")[0].sentence == "go home"


def test_grid_transcripts_need_the_grid_grammar(tmp_path):
    write_utterance(tmp_path / "src" / "s9", "u1", "bin blue at f two now", video=None)
    with pytest.raises(CorpusError, match="no clip was usable"):
        import_folder(tmp_path / "src", tmp_path / "navir", progress=False)
    import_folder(tmp_path / "src", tmp_path / "grid", grammar=GRID, progress=False)
    assert open_corpus(tmp_path / "grid").grammar is GRID


def test_cli_import(raw, tmp_path, capsys):
    assert navir(["corpus", "import", str(raw / "alice"), "--out", str(tmp_path / "c"), "--no-progress"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["imported"] == 2 and out["rejected"] == 0
    assert navir(["corpus", "import", str(raw), "--out", str(tmp_path / "s"), "--strict", "--no-progress"]) == 2
    assert "bob/bad_audio" in capsys.readouterr().err
    assert navir(["corpus", "import", str(tmp_path / "nowhere"), "--out", str(tmp_path / "n")]) == 2
    assert "no such folder" in capsys.readouterr().err


def test_env_speaks_from_imported_recordings(imported):
    from navir_env.operator import Operator

    out, _, _ = imported
    op = Operator(speakers=str(out), snr_db=-5.0)
    assert op.n_speakers == 1  # bob's only clip with video was rejected or audio-only
    audio, frames, meta = op("pick up the mouse", np.random.default_rng(0))  # "grab the mouse" was recorded
    assert meta["sentence"] == "grab the mouse" and meta["speaker"] == "alice" and meta["snr_db"] == -5.0
    assert frames.shape == (75, 44, 88) and audio.shape == (48000,)
    with pytest.raises(ValueError, match="no phrasing of 'rotate the mouse clockwise'"):
        op("rotate the mouse clockwise", np.random.default_rng(0))
    with pytest.raises(ValueError, match="unknown speakers"):
        Operator(speakers="nobody")
