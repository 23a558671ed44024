"""Babble, reverb and camera faults where users ask for them: NavirCell-v0's keywords and the CLI flags.

The library side (sources, rooms, faults) is in tests/navir_avsr/test_conditions.py.  Every
run here is tiny (one clip, one episode); the babble pool is synthesised once
per process and shared.  The noise is babble where flite is installed (its talkers
need it) and pink noise elsewhere: the plumbing under test is the same for any name.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from navir_avsr.speech.camera import DEGRADATIONS
from navir_avsr.speech.noise import NOISE_NAMES
from navir_avsr.speech.room import REVERB_META, RoomError
from tests.avsr_helpers import PLUMBING_NOISE as NOISE

SEED = 11


def navir(*argv: str) -> int:
    """``navir ARGV`` as the console command runs it: its exit code (2 for bad input)."""
    from agents.cli import main

    try:
        return main(list(argv))
    except SystemExit as exc:  # argparse's own errors
        return int(exc.code)


# -- the environment ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def resets():
    """Reset observations and infos of seed SEED under three conditions (envs closed after)."""
    import gymnasium as gym

    import navir_env  # noqa: F401  (registers NavirCell-v0)

    out = {}
    for name, kw in {"wet": dict(reverb=0.6), "dry": {}, "lips": dict(video_degrade="occlusion")}.items():
        env = gym.make("NavirCell-v0", snr_db=0.0, noise=NOISE, **kw)
        try:
            out[name] = [env.reset(seed=SEED) for _ in range(2 if name == "wet" else 1)]
        finally:
            env.close()
    return out


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return np.array_equal(a, b)


def test_env_reverb_and_babble_are_seeded(resets):
    (o1, i1), (o2, i2) = resets["wet"]
    assert _same(o1, o2)
    assert (i1["noise"], i1["snr_db"], i1["reverb"], i1["video_degrade"]) == (NOISE, 0.0, 0.6, None)
    assert i1["speaker"].startswith("unseen")


def test_env_reverb_changes_only_the_sound(resets):
    (wet, iw), = resets["wet"][:1]
    (dry, idry), = resets["dry"]
    assert idry["reverb"] is None
    # Same seed: same layout, command, speaker and SNR; only the sound differs.
    assert _same(wet["objects"], dry["objects"]) and _same(wet["robot"], dry["robot"])
    assert (iw["sentence"], iw["speaker"], iw["snr_db"]) == (idry["sentence"], idry["speaker"], idry["snr_db"])
    cw, cd = wet["command"], dry["command"]
    assert cw["audio_length"][0] == cd["audio_length"][0] and _same(cw["video"], cd["video"])
    n = int(cw["audio_length"][0])
    assert not np.allclose(cw["audio"][:n], cd["audio"][:n], atol=1e-3)


def test_env_video_degrade_changes_only_the_lips(resets):
    (dry, idry), = resets["dry"]
    (lips, il), = resets["lips"]
    assert il["video_degrade"] == "occlusion" and idry["video_degrade"] is None
    n = int(lips["command"]["video_length"][0])
    assert n == int(dry["command"]["video_length"][0])
    assert not np.array_equal(lips["command"]["video"][:n], dry["command"]["video"][:n])
    assert _same(lips["command"]["audio"], dry["command"]["audio"])  # the fault draws after the noise


def test_env_refuses_bad_conditions_at_construction():
    from navir_env.env import NavirCellEnv

    with pytest.raises(RoomError, match="RT60"):
        NavirCellEnv(reverb=9.0)
    with pytest.raises(ValueError, match="smudge"):
        NavirCellEnv(video_degrade="smudge")
    with pytest.raises(ValueError, match="clip_source"):
        NavirCellEnv(clip_source=lambda s, rng: None, reverb=0.5)


# -- help texts --------------------------------------------------------------------------
def _subparser(parser: argparse.ArgumentParser, *path: str) -> argparse.ArgumentParser:
    for name in path:
        action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = action.choices[name]
    return parser


@pytest.mark.parametrize("path", [("eval",), ("render",), ("avsr", "eval"), ("avsr", "report"), ("corpus", "export"),
                                  ("train-policy",)])
def test_every_noise_flag_names_every_noise(path):
    from agents.cli import build_parser

    p = _subparser(build_parser(), *path)
    flags = {opt: a for a in p._actions for opt in a.option_strings}
    assert all(name in flags["--noise"].help for name in NOISE_NAMES)
    assert "--reverb" in flags or path in (("avsr", "report"), ("train-policy",))
    if path in (("eval",), ("render",), ("avsr", "eval")):
        assert tuple(flags["--video-degrade"].choices) == DEGRADATIONS


# -- navir corpus export -----------------------------------------------------------------
@pytest.fixture(scope="module")
def corpus_args(tmp_path_factory):
    """A one-speaker-per-pool corpus whose cache the CLI tests of this module share (one synthesis per clip)."""
    return ["--train-speakers", "1", "--unseen-speakers", "1", "--corpus-seed", "5",
            "--cache", str(tmp_path_factory.mktemp("conditions-cache"))]


def test_corpus_export_with_babble_and_reverb(tmp_path, capsys, corpus_args):
    out = tmp_path / "wet"
    assert navir("corpus", "export", "--split", "unseen", "--count", "1", "--snr-db", "0", "--noise", NOISE,
                 "--reverb", "0.5", "--out", str(out), *corpus_args) == 0
    capsys.readouterr()
    line = json.loads((out / "manifest.jsonl").read_text())
    assert (line["noise"], line["snr_db"], line["reverb"]) == (NOISE, 0.0, 0.5)
    clip_record = json.loads((out / f"{line['id']}.json").read_text())
    assert clip_record["meta"][REVERB_META] == 0.5 and clip_record["noise"] == NOISE
    assert navir("corpus", "export", "--split", "unseen", "--count", "1", "--out", str(tmp_path / "dry"),
                 *corpus_args) == 0
    capsys.readouterr()
    assert json.loads((tmp_path / "dry" / "manifest.jsonl").read_text())["reverb"] is None


@pytest.mark.parametrize("rt60", ["9", "0", "wet"])
def test_corpus_export_refuses_a_bad_rt60_before_any_work(tmp_path, capsys, rt60, corpus_args):
    out = tmp_path / "x"
    assert navir("corpus", "export", "--count", "1", "--reverb", rt60, "--out", str(out), *corpus_args) == 2
    assert "RT60" in capsys.readouterr().err and not out.exists()


# -- navir avsr eval ---------------------------------------------------------------------
class _Ear:
    """A recognizer that keeps what it was given and always hears 'go home'."""

    def __init__(self):
        self.heard = []

    def recognize(self, audio, sample_rate, frames):
        from types import SimpleNamespace

        self.heard.append((audio.copy(), frames.copy()))
        return SimpleNamespace(sentence="go home", command=None)


def test_avsr_evaluate_applies_room_noise_and_fault_per_clip(tmp_path):
    from navir_avsr.training.evaluate import evaluate
    from tests.avsr_helpers import tiny_corpus

    corpus = tiny_corpus(tmp_path / "cache")
    runs = {}
    for name, kw in {"dry": {}, "wet": dict(reverb=0.6), "wet2": dict(reverb=0.6),
                     "lips": dict(video_degrade="blur")}.items():
        ear = _Ear()
        res = evaluate(ear, corpus, split="unseen", count=1, seed=3, **kw)
        assert (res["reverb"], res["video_degrade"]) == (kw.get("reverb"), kw.get("video_degrade"))
        runs[name] = ear.heard[0]
    assert np.array_equal(runs["wet"][0], runs["wet2"][0]) and np.array_equal(runs["wet"][1], runs["dry"][1])
    assert runs["wet"][0].shape == runs["dry"][0].shape and not np.allclose(runs["wet"][0], runs["dry"][0], atol=1e-3)
    assert np.array_equal(runs["lips"][0], runs["dry"][0]) and not np.array_equal(runs["lips"][1], runs["dry"][1])
    with pytest.raises(RoomError):
        evaluate(_Ear(), corpus, split="unseen", count=1, reverb=-1)
    with pytest.raises(ValueError, match="smudge"):
        evaluate(_Ear(), corpus, split="unseen", count=1, video_degrade="smudge")


def test_avsr_eval_cli_records_the_conditions(tmp_path, capsys, corpus_args):
    pytest.importorskip("torch")
    from tests.avsr_helpers import tiny_model_file

    model = tiny_model_file(tmp_path / "av.pt", "av")
    assert navir("avsr", "eval", "--model", str(model), "--split", "unseen", "--count", "1", "--snr-db", "0",
                 "--noise", NOISE, "--reverb", "0.4", "--video-degrade", "drop", "--json", "--no-progress",
                 "--threads", "1", *corpus_args) == 0
    out = json.loads(capsys.readouterr().out)
    got = (out["n"], out["noise"], out["snr_db"], out["reverb"], out["video_degrade"])
    assert got == (1, NOISE, 0.0, 0.4, "drop")
    assert navir("avsr", "eval", "--model", str(model), "--video-degrade", "smudge") == 2
    assert "smudge" in capsys.readouterr().err


# -- navir eval / render -----------------------------------------------------------------
def test_navir_eval_records_the_conditions_per_episode(tmp_path, capsys):
    eps = tmp_path / "eps.jsonl"
    assert navir("eval", "--modality", "oracle", "--snr-db", "0", "--noise", NOISE, "--reverb", "0.6",
                 "--video-degrade", "turn", "--episodes", "1", "--seed", str(SEED), "--verbs", "goto",
                 "--out", str(eps), "--json", "--no-progress") == 0
    s = json.loads(capsys.readouterr().out)
    assert (s["noise"], s["snr_db"], s["reverb"], s["video_degrade"]) == (NOISE, 0.0, 0.6, "turn")
    rec = json.loads(eps.read_text())
    assert (rec["noise"], rec["reverb"], rec["video_degrade"], rec["error"]) == (NOISE, 0.6, "turn", None)


@pytest.mark.parametrize("argv, needle", [
    (["eval", "--reverb", "3"], "RT60"),
    (["eval", "--reverb", "dry"], "RT60"),
    (["eval", "--video-degrade", "smudge"], "smudge"),
    (["eval", "--sweep", "--reverb", "-1"], "RT60"),
    (["render", "--out", "x.mp4", "--reverb", "0"], "RT60"),
    (["render", "--out", "x.mp4", "--video-degrade", "fog"], "fog"),
])
def test_bad_conditions_exit_2_before_any_work(no_work, capsys, argv, needle):
    assert navir(*argv, "--modality", "oracle") == 2
    assert needle in capsys.readouterr().err
    assert no_work == []


def test_sweep_and_render_pass_the_conditions_on(tmp_path, monkeypatch, capsys):
    from agents import evaluate as ev
    from agents import render

    seen = []

    def fake_evaluate(n, **kw):
        seen.append(kw)
        return {"episodes": n, "successes": n, "success_rate": 1.0, "command_accuracy": 1.0,
                "success_given_correct_decode": 1.0, "model": "oracle", "per_verb": {}, "failures": []}

    monkeypatch.setattr(ev, "evaluate", fake_evaluate)
    base = ["eval", "--sweep", "--snr-db", "0", "--modalities", "oracle", "--episodes", "1", "--verbs", "goto",
            "--out-dir", str(tmp_path / "r"), "--json", "--no-progress"]
    assert navir(*base, "--reverb", "0.3", "--video-degrade", "blur") == 0
    capsys.readouterr()
    assert (seen[-1]["reverb"], seen[-1]["video_degrade"]) == (0.3, "blur")
    row = json.loads((tmp_path / "r" / "results.jsonl").read_text().splitlines()[0])
    assert (row["reverb"], row["video_degrade"]) == (0.3, "blur")
    assert "RT60 0.3 s, blur lips" in (tmp_path / "r" / "sweep.md").read_text()
    # --resume reuses a cell only under the same conditions.
    assert navir(*base, "--reverb", "0.3", "--video-degrade", "blur", "--resume") == 0
    assert len(seen) == 1
    assert navir(*base, "--resume") == 0
    capsys.readouterr()
    assert len(seen) == 2 and seen[-1]["reverb"] is None and seen[-1]["video_degrade"] is None

    got = {}
    monkeypatch.setattr(render, "render_episode", lambda out, **kw: got.update(kw) or {"path": str(out)})
    monkeypatch.setattr("agents.cli.run._check_gl", lambda: None)
    assert navir("render", "--out", str(tmp_path / "e.mp4"), "--modality", "oracle", "--reverb", "0.8",
                 "--video-degrade", "drop") == 0
    assert got["env_kwargs"] == {"reverb": 0.8, "video_degrade": "drop"}
