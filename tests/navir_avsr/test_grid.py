"""navir_avsr.data.grid on a small GRID fixture written in the archives' layout (tests/fixtures_grid.py)."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from navir_avsr.data import lipcrop
from navir_avsr.data.grid import (
    GridCorpus,
    GridItem,
    GridLayoutError,
    GridWarning,
    iter_clips,
    load_clip,
    overlapped_split,
    speaker_id,
    unseen_speaker_split,
)
from navir_avsr.data.lipcrop import FALLBACK_MOUTH, MOUTH_BOX, LipCropWarning, crop_lips
from navir_avsr.lang.grammar import GrammarError
from navir_avsr.media.io import MediaError
from tests.fixtures_grid import ALIGNS, SENTENCES, SPEAKERS, opening, write_grid_fixture


@pytest.fixture(scope="module")
def fixture_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("grid")
    write_grid_fixture(root)
    return root


@pytest.fixture(scope="module")
def clips(fixture_root):
    corpus = GridCorpus(fixture_root)
    return {(it.speaker, it.stem): load_clip(it) for it in corpus.items()}


@pytest.fixture()
def root_copy(fixture_root, tmp_path) -> Path:
    dst = tmp_path / "grid"
    shutil.copytree(fixture_root, dst)
    return dst


def _phase(speaker: str, stem: str) -> float:
    k = list(SPEAKERS).index(speaker)
    return 0.7 * (2 * k + SPEAKERS[speaker][0].index(stem))


# --- discovery -------------------------------------------------------------------
def test_discovers_the_archive_layout(fixture_root):
    with warnings.catch_warnings():
        warnings.simplefilter("error", GridWarning)  # a clean root warns about nothing
        corpus = GridCorpus(fixture_root)
    assert corpus.speakers == ("s1", "s2")
    assert len(corpus) == 4 and not corpus.incomplete and not corpus.unassigned
    by_key = {(i.speaker, i.stem): i for i in corpus.items()}
    assert by_key["s1", "bbaf2n"].video == fixture_root / "s1" / "bbaf2n.mpg"
    assert by_key["s1", "bbaf2n"].audio == fixture_root / "audio_25k" / "s1" / "bbaf2n.wav"
    assert by_key["s1", "bbaf2n"].align == fixture_root / "alignments" / "s1" / "align" / "bbaf2n.align"
    assert by_key["s2", "sgbp4s"].video == fixture_root / "s2" / "video" / "mpg_6000" / "sgbp4s.mpg"
    assert by_key["s2", "sgbp4s"].audio == fixture_root / "audio_50k" / "s2_50kHz" / "sgbp4s.wav"
    assert [i.stem for i in corpus.items(speakers=[2])] == ["bbaf2n", "sgbp4s"]
    assert [i.speaker for i in corpus.items("s1")] == ["s1", "s1"]


def test_speaker_id_normalises():
    assert [speaker_id(s) for s in (1, "1", "s1", "S01", "s1_50kHz")] == ["s1"] * 5
    with pytest.raises(GridLayoutError, match="not a GRID speaker"):
        speaker_id("video")


def test_duplicates_pick_the_shallowest_path(root_copy):
    (root_copy / "s1" / "video" / "mpg_6000").mkdir(parents=True)
    shutil.copy(root_copy / "s1" / "bbaf2n.mpg", root_copy / "s1" / "video" / "mpg_6000" / "bbaf2n.mpg")
    (root_copy / "audio_50k" / "s1_50kHz").mkdir(parents=True)
    shutil.copy(root_copy / "audio_25k" / "s1" / "bbaf2n.wav", root_copy / "audio_50k" / "s1_50kHz" / "bbaf2n.wav")
    item = GridCorpus(root_copy).items("s1")[0]
    assert item.video == root_copy / "s1" / "bbaf2n.mpg"
    assert item.audio == root_copy / "audio_25k" / "s1" / "bbaf2n.wav"


def test_speakerless_align_folder_serves_a_single_speaker_root(root_copy):
    # Sheffield's align tar extracted in place gives ROOT/align/<stem>.align.
    shutil.rmtree(root_copy / "s2")
    shutil.rmtree(root_copy / "audio_50k")
    shutil.move(str(root_copy / "alignments" / "s1" / "align"), str(root_copy / "align"))
    shutil.rmtree(root_copy / "alignments")
    corpus = GridCorpus(root_copy)
    assert corpus.speakers == ("s1",)
    assert corpus.items()[0].align == root_copy / "align" / "bbaf2n.align"


def test_speakerless_files_are_ambiguous_with_several_speakers(root_copy):
    (root_copy / "align").mkdir()
    (root_copy / "align" / "pbwj3s.align").write_text("0 100 sil\n")
    with pytest.warns(GridWarning, match="no speaker folder"):
        corpus = GridCorpus(root_copy)
    assert corpus.unassigned == [root_copy / "align" / "pbwj3s.align"]
    assert len(corpus) == 4
    with pytest.raises(GridLayoutError, match="no speaker folder"):
        GridCorpus(root_copy, strict=True)


# --- clips -----------------------------------------------------------------------
def test_fixture_loads_into_clips(clips):
    assert len(clips) == 4
    for (speaker, stem), clip in clips.items():
        assert clip.speaker == speaker
        assert clip.sentence == SENTENCES[stem]
        assert abs(len(clip.frames) - 75) <= 1
        assert clip.frame_size == (44, 88) and clip.frames.dtype == np.uint8
        assert clip.fps == pytest.approx(25.0)
        assert clip.sample_rate == 16000
        assert abs(clip.audio.size - 48000) <= 16  # 3 s resampled from 25 or 50 kHz
        # Word timings are GRID units / 25000, silences and short pauses dropped.
        spoken = [(s / 25000, e / 25000, w) for s, e, w in ALIGNS[stem] if w not in ("sil", "sp")]
        assert [w.word for w in clip.words] == [w for _, _, w in spoken]
        assert [w.start for w in clip.words] == pytest.approx([s for s, _, _ in spoken])
        assert [w.end for w in clip.words] == pytest.approx([e for _, e, _ in spoken])
        assert clip.meta["stem"] == stem and clip.meta["corpus"] == "grid"
    first = clips["s1", "bbaf2n"].words[0]
    assert (first.word, first.start, first.end) == ("bin", pytest.approx(0.95), pytest.approx(1.18))
    assert clips["s2", "bbaf2n"].meta["source_frame_size"] == [576, 720]
    assert clips["s1", "bbaf2n"].meta["source_frame_size"] == [288, 360]


def test_audio_follows_the_drawn_mouth(clips):
    # The fixture's tone is loud when the mouth is open; resampling must keep that timing.
    clip = clips["s2", "sgbp4s"]
    env = np.abs(clip.audio[: 75 * 640]).reshape(75, 640).mean(1)
    assert np.corrcoef(env, opening(75, _phase("s2", "sgbp4s")))[0, 1] > 0.95


def test_lip_crop_follows_the_mouth(clips):
    """The Haar path finds the drawn face and the crop tracks the mouth.

    Threshold: a crop that holds the mouth gets darker (and more varied) exactly as the
    dark mouth interior grows, so its correlation with the drawn opening is near 1 (0.98 to
    0.99 here, the rest is MPEG-1 noise); a crop that misses the mouth would hold skin only
    and correlate near 0.  0.9 separates the two with room for codec noise.
    """
    for (speaker, stem), clip in clips.items():
        assert clip.meta["lip_crop"] == "haar", clip.meta
        flat = clip.frames.reshape(len(clip.frames), -1).astype(np.float64)
        op = opening(len(clip.frames), _phase(speaker, stem))
        assert np.corrcoef(255 - flat.mean(1), op)[0, 1] > 0.9
        assert np.corrcoef(flat.std(1), op)[0, 1] > 0.9
        # The crop is centred near the drawn mouth (frame centre, 0.48 H + 43/360 W down).
        h, w = clip.meta["source_frame_size"]
        x, y, bw, bh = clip.meta["mouth_box"]
        assert abs(x + bw / 2 - w / 2) < 0.03 * w
        assert abs(y + bh / 2 - (0.48 * h + 43 * w / 360)) < 0.05 * h
        assert bw / bh == pytest.approx(2.0, rel=0.02)


def test_haar_path_with_a_mocked_detector():
    frames = np.zeros((30, 288, 360), np.uint8)
    frames[:, 155:175, 150:210] = 255  # a bright patch where the box puts the mouth (y 164.8, x 180)
    calls = []

    def detector(frame):
        calls.append(1)
        if len(calls) == 2:
            return np.array([[5, 5, 40, 40]])  # a stray box: rejected as an outlier
        return np.array([[100, 40, 160, 160], [0, 0, 20, 20]])  # largest first

    out, meta = crop_lips(frames, size=(44, 88), detector=detector, detect_every=5)
    assert meta["lip_crop"] == "haar" and meta["face_detections"] == "7/7"
    assert meta["face_box"] == [100.0, 40.0, 160.0, 160.0]
    cx, cy, cw = 100 + MOUTH_BOX["cx"] * 160, 40 + MOUTH_BOX["cy"] * 160, MOUTH_BOX["width"] * 160
    x, y, w, h = meta["mouth_box"]
    assert (x + w / 2, y + h / 2, w, h) == pytest.approx((cx, cy, cw, cw / 2), abs=0.6)
    assert out.shape == (30, 44, 88) and out.dtype == np.uint8
    assert out[:, 22, 44].min() == 255  # the crop's centre is the bright mouth patch


def test_fallback_crop_when_no_face(fixture_root, monkeypatch):
    monkeypatch.setattr(lipcrop, "detect_faces", lambda frame: np.zeros((0, 4)))
    item = GridCorpus(fixture_root).items("s1")[0]
    clip = load_clip(item, size=(32, 64))
    assert clip.meta["lip_crop"] == "fallback" and clip.meta["face_box"] is None
    assert clip.frame_size == (32, 64) and abs(len(clip.frames) - 75) <= 1
    x, y, w, h = clip.meta["mouth_box"]
    assert (x + w / 2, y + h / 2, w) == pytest.approx(
        (FALLBACK_MOUTH["cx"] * 360, FALLBACK_MOUTH["cy"] * 288, FALLBACK_MOUTH["width"] * 360), abs=0.6
    )


def test_crop_lips_pads_at_the_frame_edge():
    frames = np.full((3, 100, 100), 7, np.uint8)
    out, meta = crop_lips(frames, size=(10, 20), detector=lambda f: np.array([[-40, -40, 60, 60]]))
    assert out.shape == (3, 10, 20) and (out == 7).all() and meta["lip_crop"] == "haar"


def test_iter_clips_with_progress(fixture_root, capsys):
    out = list(iter_clips(fixture_root, speakers=["s1"], progress=True, size=(22, 44)))
    assert [c.sentence for c in out] == [SENTENCES["bbaf2n"], SENTENCES["lgaz8n"]]
    assert all(c.frame_size == (22, 44) for c in out)
    assert "GRID" in capsys.readouterr().err


# --- splits ----------------------------------------------------------------------
def _fake_items(speakers, stems):
    return [GridItem(s, st, Path(f"{s}/{st}.mpg"), Path(f"{s}/{st}.wav"), Path(f"{s}/{st}.align"))
            for s in speakers for st in stems]


def test_unseen_speaker_split():
    ids = unseen_speaker_split()
    assert ids.test == ["s1", "s2", "s20", "s22"]
    assert len(ids.train) == 29 and "s21" not in ids.train and not set(ids.train) & set(ids.test)
    items = _fake_items(["s1", "s3", "s20", "s34"], ["bbaf2n", "lgaz8n"])
    split = unseen_speaker_split(items)
    assert {i.speaker for i in split.test} == {"s1", "s20"} and {i.speaker for i in split.train} == {"s3", "s34"}


def test_overlapped_split_shares_speakers_not_sentences(fixture_root):
    stems = [f"{c}{k}{p}{ltr}{d}{a}" for c, k, p, ltr, d, a in zip("blps" * 50, "bgrw" * 50, "abiw" * 50,
                                                                    "abcdefghij" * 20, "0123456789" * 20, "anps" * 50)]
    items = _fake_items(["s3", "s4", "s5"], sorted(set(stems)))
    split = overlapped_split(items, seed=1)
    assert not {i.stem for i in split.train} & {i.stem for i in split.test}
    for s in ("s3", "s4", "s5"):
        n_test = sum(i.speaker == s for i in split.test)
        n_all = sum(i.speaker == s for i in items)
        assert 0.2 < n_test / n_all < 0.3
    assert overlapped_split(items, seed=1) == split and overlapped_split(items, seed=2) != split
    # On the fixture, bbaf2n (said by both speakers) stays on one side.
    real = overlapped_split(GridCorpus(fixture_root).items(), seed=0)
    sides = {("train" if i in real.train else "test") for i in real.train + real.test if i.stem == "bbaf2n"}
    assert len(sides) == 1
    with pytest.raises(ValueError, match="test_fraction"):
        overlapped_split(items, seed=0, test_fraction=1.0)


# --- bad input -------------------------------------------------------------------
def test_missing_and_empty_root(tmp_path):
    with pytest.raises(GridLayoutError, match="does not exist") as e:
        GridCorpus(tmp_path / "nowhere")
    assert "nowhere" in str(e.value)
    (tmp_path / "empty" / "s1").mkdir(parents=True)
    with pytest.raises(GridLayoutError, match="no complete GRID utterance"):
        GridCorpus(tmp_path / "empty")


def test_speaker_without_videos(root_copy):
    for sub in ("audio_25k", "alignments"):
        (root_copy / sub / "s3").mkdir(parents=True)
    shutil.copy(root_copy / "audio_25k" / "s1" / "bbaf2n.wav", root_copy / "audio_25k" / "s3" / "bbaf2n.wav")
    shutil.copy(root_copy / "alignments" / "s1" / "align" / "bbaf2n.align",
                root_copy / "alignments" / "s3" / "bbaf2n.align")
    with pytest.warns(GridWarning, match="s3/bbaf2n lacks its video"):
        corpus = GridCorpus(root_copy)
    assert corpus.speakers == ("s1", "s2")
    with pytest.raises(GridLayoutError, match=r"speaker s3 has no complete utterance \(no videos at all\)"):
        corpus.items(["s3"])
    with pytest.raises(GridLayoutError, match="no files for speaker s7"):
        corpus.items(["s7"])


def test_mpg_without_align_is_skipped_with_a_warning(root_copy):
    (root_copy / "alignments" / "s1" / "align" / "lgaz8n.align").unlink()
    with pytest.warns(GridWarning, match="skipped 1 incomplete utterance.*s1/lgaz8n lacks its align file"):
        corpus = GridCorpus(root_copy)
    assert [(i.speaker, i.stem) for i in corpus.items()] == [("s1", "bbaf2n"), ("s2", "bbaf2n"), ("s2", "sgbp4s")]
    assert corpus.incomplete[0].missing == ("align",)
    with pytest.raises(GridLayoutError, match="s1/lgaz8n .* no align file"):
        GridCorpus(root_copy, strict=True)


def _item(root: Path, speaker: str = "s1", stem: str = "bbaf2n") -> GridItem:
    return next(i for i in GridCorpus(root).items() if (i.speaker, i.stem) == (speaker, stem))


def test_truncated_video_names_the_file(root_copy):
    item = _item(root_copy)
    data = item.video.read_bytes()
    item.video.write_bytes(data[: len(data) // 4])
    with pytest.raises(MediaError, match=r"bbaf2n\.mpg") as e:
        load_clip(item)
    assert "truncated" in str(e.value) or "unreadable" in str(e.value)
    item.video.write_bytes(b"not an mpeg stream at all" * 10)
    with pytest.raises(MediaError, match=r"bbaf2n\.mpg"):
        load_clip(item)


def test_bad_audio_names_the_file(root_copy):
    item = _item(root_copy)
    data = item.audio.read_bytes()
    item.audio.write_bytes(data[: len(data) // 2])
    with pytest.raises(MediaError, match=r"bbaf2n\.wav: audio lasts 1\.\d+ s .*truncated"):
        load_clip(item)
    item.audio.write_bytes(b"RIFF\x00\x00")
    with pytest.raises(MediaError, match=r"bbaf2n\.wav: unreadable audio"):
        load_clip(item)


def test_non_grid_alignment_names_the_file_and_word(root_copy):
    item = _item(root_copy)
    item.align.write_text("0 23750 sil\n23750 29500 bin\n29500 34000 blue\n34000 35500 at\n35500 41000 w\n"
                          "41000 47250 two\n47250 53000 now\n53000 74500 sil\n")  # GRID has no letter w
    with pytest.raises(GrammarError, match=r"bbaf2n\.align: .*'w'"):
        load_clip(item)
    item.align.write_text("0 23750 sil\n23750 bin\n")
    with pytest.raises(MediaError, match=r"bbaf2n\.align:2"):
        load_clip(item)
    item.align.write_text("0 74500 sil\n")
    with pytest.raises(GrammarError, match=r"bbaf2n\.align: empty sentence"):
        load_clip(item)


def test_iter_clips_can_skip_bad_utterances(root_copy):
    _item(root_copy, "s2", "sgbp4s").video.write_bytes(b"garbage")
    with pytest.raises(MediaError):
        list(iter_clips(root_copy, speakers=["s2"]))
    with pytest.warns(GridWarning, match="skipped s2/sgbp4s"):
        out = list(iter_clips(root_copy, speakers=["s2"], skip_errors=True))
    assert [c.sentence for c in out] == [SENTENCES["bbaf2n"]]


def test_missing_cascade_falls_back_with_a_warning(monkeypatch):
    import cv2

    monkeypatch.setattr(lipcrop, "_detector_cache", {})
    monkeypatch.setattr(cv2.data, "haarcascades", "/nonexistent/")
    frames = np.full((10, 288, 360), 100, np.uint8)
    with pytest.warns(LipCropWarning, match="cascade .* missing"):
        out, meta = crop_lips(frames)
    assert meta["lip_crop"] == "fallback" and out.shape == (10, 44, 88)
