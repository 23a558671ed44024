"""``navir avsr ...`` through a harness that raises the handlers' UserError (``navir`` itself prints it, exit 2)."""

import json

import pytest
import torch

from agents.cli import avsr as avsr_cli
from agents.cli.args import NavirParser, UserError
from navir_avsr.model.recognizer import Recognizer
from tests.avsr_helpers import SPEC, tiny_model_file

CORPUS = ["--train-speakers", "1", "--unseen-speakers", "1", "--corpus-seed", str(SPEC.seed)]


def navir(*argv):
    p = NavirParser(prog="navir")
    avsr_cli.add_commands(p.add_subparsers(dest="command", required=True))
    args = p.parse_args(list(argv))
    return args.func(args)


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("cli")
    # The CLI's corpus is CorpusSpec(seed, speakers) with the default name: build one that matches.
    from navir_avsr.data.corpus import Corpus, CorpusSpec

    corpus = Corpus(CorpusSpec(seed=SPEC.seed, train_speakers=1, unseen_speakers=1), cache_dir=root / "cache")
    return root, corpus, tiny_model_file(root / "av.pt", "av"), tiny_model_file(root / "audio.pt", "audio")


def test_eval_prints_json(env, capsys):
    root, corpus, av, _ = env
    assert navir("avsr", "eval", "--model", str(av), "--count", "2", "--snr-db", "-10", "--json", "--no-progress",
                 "--cache", str(root / "cache"), *CORPUS) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n"] == 2 and 0 <= out["wer"] and 0 <= out["command_accuracy"] <= 1 and out["snr_db"] == -10
    assert out["model"]["params"] > 0 and "torch" in out["versions"]


def test_recognize_exported_files(env, capsys):
    from navir_avsr.data.export import export_split

    root, corpus, av, audio = env
    export_split(corpus, "unseen", 1, root / "export", snr_db=0.0, progress=False, sheet=False)
    wav = next((root / "export").glob("*.wav"))
    mp4 = wav.with_suffix(".mp4")
    assert navir("avsr", "recognize", str(wav), "--video", str(mp4), "--model", str(av), "--json") == 0
    out = json.loads(capsys.readouterr().out)
    assert out["sentence"] and out["command"]["verb"] and "reliable" in out
    assert navir("avsr", "recognize", str(wav), "--model", str(audio), "--json") == 0
    capsys.readouterr()
    with pytest.raises(UserError, match="needs --video"):
        navir("avsr", "recognize", str(wav), "--model", str(av))
    with pytest.raises(UserError, match="no model named|not shipped"):
        navir("avsr", "recognize", str(wav), "--model", "lidar")
    bad = root / "bad.wav"
    bad.write_bytes(b"RIFF....WAVEfmt nonsense")
    with pytest.raises(UserError):
        navir("avsr", "recognize", str(bad), "--model", str(audio))


def test_recognize_refuses_a_recording_longer_than_a_command(env, tmp_path):
    import numpy as np

    from navir_avsr.media.io import write_wav

    audio = env[3]
    long = tmp_path / "ten_minutes.wav"
    rng = np.random.default_rng(0)
    write_wav(long, (0.1 * rng.standard_normal(16000 * 600)).astype(np.float32), 16000)
    with pytest.raises(UserError, match=r"cannot recognise: audio lasts 600\.0 s"):
        navir("avsr", "recognize", str(long), "--model", str(audio))


def test_train_qat_without_init_and_bad_noise_are_user_errors(env):
    root = env[0]
    with pytest.raises(UserError, match="--init"):
        navir("avsr", "train", "--qat", "--out", str(root / "x"))
    with pytest.raises(UserError, match="unknown noise"):
        navir("avsr", "train", "--noise", "lawnmower", "--out", str(root / "x"))
    with pytest.raises(UserError, match="alpha"):
        navir("avsr", "train", "--alpha-spec", "0", "--out", str(root / "x"))


def test_train_runs_a_step_and_writes_a_checkpoint(env, capsys):
    root = env[0]
    assert navir("avsr", "train", "--modality", "audio", "--out", str(root / "run"), "--epochs", "1", "--batch", "2",
                 "--max-clips", "2", "--val-count", "1", "--threads", "1", "--no-progress",
                 "--cache", str(root / "cache"), *CORPUS) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["steps"] == 1 and (root / "run" / "last.pt").is_file()
    assert navir("avsr", "train", "--modality", "audio", "--out", str(root / "run2"), "--epochs", "1", "--batch", "2",
                 "--max-clips", "2", "--val-count", "1", "--threads", "1", "--no-progress", "--alpha-spec", "0.0625",
                 "--cache", str(root / "cache"), *CORPUS) == 0
    capsys.readouterr()
    assert Recognizer.load(root / "run2" / "last.pt").model.config["alpha_spec"] == 0.0625


def test_energy_and_report(env, capsys):
    root, corpus, av, audio = env
    assert navir("avsr", "energy", "--model", str(av), "--count", "1", "--cache", str(root / "cache"), *CORPUS) == 0
    table = capsys.readouterr().out
    assert "| av (av) |" in table and "video (GRID, paper)" in table
    assert navir("avsr", "report", "--model", f"av_noisy/float={av}", "--model", f"audio_noisy/float={audio}",
                 "--count", "1", "--snrs", "-10,0", "--out", str(root / "rep"), "--cache", str(root / "cache"),
                 *CORPUS) == 0
    md = (root / "rep" / "report.md").read_text()
    assert md.count("not trained") >= 2 * 5 and (root / "rep" / "results.json").is_file()
    from navir_avsr.training.report import CONDITIONS

    blob = json.loads((root / "rep" / "results.json").read_text())
    assert set(blob["conditions"]) | set(blob["conditions_skipped"]) == {c[0] for c in CONDITIONS}
    assert set(blob["conditions_skipped"]) <= {c[0] for c in CONDITIONS if c[1] == "babble"}
    assert all(set(r) == {"audio", "av"} for r in blob["conditions"].values())
    assert "av >= max(audio, video)" in md
    # The audio-only model hears no lips: a camera fault leaves its score as it is clean.
    faults = [c[0] for c in CONDITIONS if c[4] is not None]
    assert all(blob["conditions"][f]["audio"] == blob["conditions"]["clean"]["audio"] for f in faults)
    with pytest.raises(UserError, match="ROW/VARIANT"):
        navir("avsr", "report", "--model", "nonsense", "--out", str(root / "rep2"))
    with pytest.raises(UserError, match="--snrs: SNR must be a number"):
        navir("avsr", "report", "--model", f"av_noisy/float={av}", "--snrs", "-10,loud", "--out", str(root / "rep2"))


def test_conditions_table_flags_a_fusion_below_the_better_stream():
    from navir_avsr.training.report import CONDITIONS, conditions_table

    clean, babble = CONDITIONS[0][0], CONDITIONS[3][0]
    res = {clean: {"audio": {"command_accuracy": 0.9}, "video": {"command_accuracy": 0.8},
                   "av": {"command_accuracy": 0.95}},
           babble: {"audio": {"command_accuracy": 0.1}, "video": {"command_accuracy": 0.8},
                    "av": {"command_accuracy": 0.7}}}
    rows = {line.split(" | ")[0].strip("| "): line for line in conditions_table(res).splitlines()[2:]}
    assert set(rows) == {clean, babble}
    assert rows[clean].endswith("| yes |")
    assert "**no** (-10.0)" in rows[babble]


@pytest.mark.parametrize("argv, says", [
    (["--modality", "audio", "--fusion"], "--fusion is an av model's head"),
    (["--modality", "audio", "--audio-fault-p", "0.2"], "av model"),
    (["--modality", "av", "--video-loss-p", "0.7", "--audio-fault-p", "0.7"], "at most 1"),
    (["--modality", "av", "--codec-p", "1.5"], "codec_p is a probability"),
    (["--modality", "av", "--sparsity-ramp", "-3"], "sparsity_ramp"),
])
def test_train_refuses_bad_stream_settings_before_any_work(env, tmp_path, argv, says):
    from agents.cli.args import UserError

    root, *_ = env
    with pytest.raises(UserError, match=says):
        navir("avsr", "train", *argv, "--out", str(tmp_path / "run"), "--cache", str(root / "cache"), *CORPUS)
    assert not (tmp_path / "run").exists()
