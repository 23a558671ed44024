"""Corpus splits, the on-disk cache (atomic writes, resume after a kill, corrupt entries), export."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from navir_avsr.data.corpus import Corpus, CorpusSpec
from navir_avsr.lang.grammar import SENTENCES, parse

ROOT = Path(__file__).resolve().parents[2]
SPEC = CorpusSpec(name="test", seed=3, train_speakers=3, unseen_speakers=2)


@pytest.fixture
def corpus(tmp_path):
    return Corpus(SPEC, cache_dir=tmp_path / "cache")


def test_unseen_protocol_holds_out_speakers(corpus):
    train, test = corpus.items("train", "unseen"), corpus.items("test", "unseen")
    assert len(train) == 3 * len(SENTENCES) and len(test) == 2 * len(SENTENCES)
    train_spk = {corpus.speakers["train"][i.speaker_index].id for i in train}
    test_spk = {corpus.speakers["unseen"][i.speaker_index].id for i in test}
    assert len(train_spk) == 3 and len(test_spk) == 2 and not train_spk & test_spk
    assert corpus.items("unseen") == test  # shorthand


def test_overlapped_protocol_holds_out_sentences(corpus):
    train, test = corpus.items("train", "overlapped"), corpus.items("overlapped")
    train_s, test_s = {i.sentence for i in train}, {i.sentence for i in test}
    assert not train_s & test_s and train_s | test_s == set(SENTENCES)
    assert abs(len(test_s) / len(SENTENCES) - 0.2) < 0.01
    assert {i.speaker_index for i in train} == {i.speaker_index for i in test}
    assert all(i.speaker_pool == "train" for i in test)


def test_items_are_seeded(tmp_path):
    a = Corpus(SPEC, cache_dir=tmp_path).items("overlapped")
    b = Corpus(SPEC, cache_dir=tmp_path).items("overlapped")
    c = Corpus(CorpusSpec(name="test", seed=4, train_speakers=3, unseen_speakers=2),
               cache_dir=tmp_path).items("overlapped")
    assert a == b
    assert {i.sentence for i in a} != {i.sentence for i in c}
    assert len({i.clip_id for i in a}) == len(a)


def test_bad_split_names(corpus):
    with pytest.raises(ValueError, match="unknown split"):
        corpus.items("validation")
    with pytest.raises(ValueError, match="unknown protocol"):
        corpus.items("train", "random")


def test_cache_round_trip_is_exact(corpus):
    item = corpus.items("test")[5]
    fresh = corpus.synthesise(item)
    assert not corpus.is_cached(item)
    corpus.build([item], workers=1, progress=False)
    cached = corpus.load(item)
    assert np.array_equal(cached.audio, fresh.audio) and np.array_equal(cached.frames, fresh.frames)
    assert cached.words == fresh.words and cached.sentence == item.sentence
    assert corpus.build([item], workers=1, progress=False) == 0  # nothing left to do


def test_corrupt_cache_entry_is_rebuilt_not_served(corpus):
    item = corpus.items("train")[0]
    corpus.build([item], workers=1, progress=False)
    good = corpus.load(item)
    corpus.path(item).write_bytes(b"PK\x03\x04 truncated")
    again = corpus.load(item)
    assert np.array_equal(again.audio, good.audio)


@pytest.mark.slow
def test_parallel_build_matches_serial(tmp_path):
    items_a = Corpus(SPEC, cache_dir=tmp_path / "a").items("train")[:6]
    a, b = Corpus(SPEC, cache_dir=tmp_path / "a"), Corpus(SPEC, cache_dir=tmp_path / "b")
    assert a.build(items_a, workers=2, progress=False) == 6
    b.build(items_a, workers=1, progress=False)
    for it in items_a:
        assert np.array_equal(a.load(it).frames, b.load(it).frames)


@pytest.mark.slow
def test_killed_build_resumes_without_corrupt_entries(tmp_path):
    cache = tmp_path / "cache"
    code = (
        "from navir_avsr.data.corpus import Corpus, CorpusSpec\n"
        f"c = Corpus(CorpusSpec(name='test', seed=3, train_speakers=3, unseen_speakers=2), cache_dir={str(cache)!r})\n"
        "c.build(c.items('train')[:60], workers=1, progress=False)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT)
    clip_dir = Corpus(SPEC, cache_dir=cache).clip_dir
    deadline = time.time() + 60
    while time.time() < deadline and len(list(clip_dir.glob("[!.]*.npz"))) < 4:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = sorted(clip_dir.glob("[!.]*.npz"))
    assert 4 <= len(done) < 60, "the build must be killed mid-way for this test to mean anything"
    for path in done:  # every file that bears a clip's name is complete
        with np.load(path, allow_pickle=False) as z:
            assert z["frames"].ndim == 3 and z["audio"].size > 0
    corpus = Corpus(SPEC, cache_dir=cache)
    items = corpus.items("train")[:60]
    assert corpus.build(items, workers=1, progress=False) == 60 - len(done)
    assert not corpus.missing(items)
    assert not list(clip_dir.glob(".*tmp*")), "stale temporary files are cleaned up on resume"


def test_export_writes_clips_manifest_and_contact_sheet(corpus, tmp_path):
    from navir_avsr.data.export import export_split
    from navir_avsr.media.clip import Clip

    out = tmp_path / "export"
    manifest = export_split(corpus, "test", 3, out, snr_db=-5.0, noise="drilling", seed=1, progress=False)
    lines = [json.loads(line) for line in manifest.read_text().splitlines()]
    assert len(lines) == 3
    for line in lines:
        assert {"id", "sentence", "command", "speaker", "snr_db"} <= set(line)
        assert line["command"] == parse(line["sentence"]).to_dict() and line["snr_db"] == -5.0
        for ext in ("wav", "mp4", "align", "json"):
            assert (out / f"{line['id']}.{ext}").is_file()
        clip = Clip.load(out, line["id"])
        assert clip.sentence == line["sentence"] and clip.noise == "drilling"
    assert (out / "contact_sheet.png").stat().st_size > 1000
    # Same seed, same clips; a noisy export differs from a clean one.
    again = export_split(corpus, "test", 3, tmp_path / "again", snr_db=-5.0, noise="drilling", seed=1, progress=False,
                         sheet=False)
    assert [json.loads(line)["id"] for line in again.read_text().splitlines()] == [row["id"] for row in lines]
    clean = export_split(corpus, "test", 3, tmp_path / "clean", seed=1, progress=False, sheet=False)
    first = lines[0]["id"]
    noisy_audio = Clip.load(out, first).audio
    clean_audio = Clip.load(tmp_path / "clean", first).audio
    assert json.loads(clean.read_text().splitlines()[0])["snr_db"] is None
    assert np.mean((noisy_audio - clean_audio) ** 2) > 0.1 * np.mean(clean_audio**2)


def test_export_rejects_bad_requests(corpus, tmp_path):
    from navir_avsr.data.export import export_split

    with pytest.raises(ValueError, match="cannot export"):
        export_split(corpus, "test", 10**6, tmp_path / "x", progress=False)
    with pytest.raises(ValueError, match="at least 1"):
        export_split(corpus, "test", 0, tmp_path / "x", progress=False)
    with pytest.raises(ValueError, match="SNR"):
        export_split(corpus, "test", 1, tmp_path / "x", snr_db=float("nan"), progress=False)
    with pytest.raises(ValueError):
        export_split(corpus, "test", 1, tmp_path / "x", snr_db=0.0, noise="no-such-noise", progress=False)


def test_cli_export_and_errors(tmp_path, capsys):
    from agents.cli import main

    args = ["corpus", "export", "--train-speakers", "3", "--unseen-speakers", "2", "--corpus-seed", "3",
            "--cache", str(tmp_path / "cache"), "--count", "2", "--out", str(tmp_path / "o"), "--snr-db", "-10"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert Path(out["manifest"]).is_file() and Path(out["contact_sheet"]).is_file()

    def ids(d):
        return [json.loads(line)["id"] for line in (d / "manifest.jsonl").read_text().splitlines()]

    first = ids(tmp_path / "o")
    assert main(args[:-4] + ["--out", str(tmp_path / "o2"), "--seed", "9"]) == 0
    capsys.readouterr()
    assert ids(tmp_path / "o2") != first  # --seed picks other clips
    assert main(args[:-2] + ["--snr-db", "0", "--noise", str(tmp_path / "missing-folder")]) == 2
    assert "missing-folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["corpus", "export", "--count", "0", "--out", str(tmp_path / "z")])


def _dead_pid() -> int:
    """The PID of a child that has exited and been reaped (so no process of this host has it, for now)."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_build_removes_only_temporaries_whose_writer_is_gone(corpus):
    from navir_avsr.runtime.atomic import AtomicFile

    clip_dir = corpus.clip_dir
    clip_dir.mkdir(parents=True)
    mine = AtomicFile(clip_dir / "a.npz")  # this process is writing it
    mine.tmp.write_bytes(b"in flight")
    dead = clip_dir / f".b.npz.{_dead_pid()}.7f00ab.tmp"  # a killed writer's leftover
    dead.write_bytes(b"stale")
    fresh = clip_dir / ".c.npz.tmp"  # no PID in the name, younger than the age limit: kept
    fresh.write_bytes(b"?")
    old = clip_dir / ".d.npz.tmp"  # no PID, past the age limit: removed
    old.write_bytes(b"?")
    os.utime(old, (time.time() - 2 * 3600,) * 2)
    assert corpus.build([], workers=1, progress=False) == 0  # nothing to build; the clean-up still runs
    assert mine.tmp.exists() and fresh.exists()
    assert not dead.exists() and not old.exists()
    assert mine.commit().read_bytes() == b"in flight"  # the live writer's atomic write completes


def test_build_beside_another_process_writing_never_breaks_its_write(corpus):
    """A second process holds a temporary in the clip folder while a build starts; its rename must succeed."""
    clip_dir = corpus.clip_dir
    clip_dir.mkdir(parents=True)
    code = (
        "import sys\n"
        "from navir_avsr.runtime.atomic import AtomicFile\n"
        f"f = AtomicFile({str(clip_dir / 'x.npz')!r})\n"
        "f.tmp.write_bytes(b'from the child')\n"
        "print(f.tmp, flush=True)\n"
        "sys.stdin.readline()\n"
        "f.commit()\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        tmp = Path(proc.stdout.readline().strip())
        assert tmp.exists() and str(proc.pid) in tmp.name
        corpus.build([], workers=1, progress=False)
        corpus.build(corpus.items("test")[:1], workers=1, progress=False)
        assert tmp.exists(), "a build removed a live process's temporary"
        _, err = proc.communicate("go\n", timeout=60)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 0, err
    assert (clip_dir / "x.npz").read_bytes() == b"from the child"


def test_folder_corpus_writer_leaves_a_live_writers_temporary(tmp_path):
    from navir_avsr.data.folder import FolderCorpusWriter
    from navir_avsr.lang.grammar import NAVIR
    from navir_avsr.runtime.atomic import AtomicFile

    clips = tmp_path / "mine" / "clips"
    clips.mkdir(parents=True)
    (clips / "old.npz").write_bytes(b"an earlier import's clip")
    live = AtomicFile(clips / "a.npz")
    live.tmp.write_bytes(b"in flight")
    dead = clips / f".b.npz.{_dead_pid()}.7f00ab.tmp"
    dead.write_bytes(b"stale")
    FolderCorpusWriter(tmp_path / "mine", NAVIR)
    assert live.tmp.exists() and not dead.exists() and not (clips / "old.npz").exists()
