"""bench/heldout_engine.py: the Festival test set, its cache, the JSGF grammar and the scores.

The end-to-end tests synthesize three clips with Festival's ``ked_diphone``
(the voice training never heard) and score them with the shipped ``video``
model and pocketsphinx; they skip where festival, the voice or pocketsphinx
is missing.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from navir_avsr.lang.grammar import NAVIR, parse
from navir_avsr.speech.festival import FESTIVAL_VOICES, festival_voices_installed
from tests.script_helpers import load_script

ROOT = Path(__file__).resolve().parents[2]
# Three different commands, so a mix-up of files or labels cannot go unnoticed.
SENTENCES = ("go up", "grab the green cube", "put the mouse in the bin")
VOICE = "ked_diphone"


@pytest.fixture(scope="module")
def bench():
    """The bench script as a module (bench/ is not a package)."""
    module = load_script("bench/heldout_engine.py", "heldout_engine")
    return module


@pytest.fixture(scope="module")
def sphinx():
    return pytest.importorskip("pocketsphinx")


@pytest.fixture(scope="module")
def festival_ready():
    if shutil.which("flite") is None:
        pytest.skip("the bench's babble condition needs flite (its talkers speak with it)")
    if shutil.which("festival") is None or VOICE not in festival_voices_installed():
        pytest.skip(f"festival with the {VOICE} voice is not installed")


# -- the plan (no synthesis) ----------------------------------------------------------

def test_plan_speaks_each_sentence_with_every_voice_and_balances_rates(bench):
    items = bench.plan_items(FESTIVAL_VOICES, (150, 175, 200), count=6, seed=3)
    assert len(items) == 6 * len(FESTIVAL_VOICES)
    assert len({it.clip_id for it in items}) == len(items)
    by_sentence: dict[str, list] = {}
    for it in items:
        by_sentence.setdefault(it.sentence, []).append(it)
    assert len(by_sentence) == 6 and all(s in NAVIR.sentences for s in by_sentence)
    for group in by_sentence.values():
        assert sorted(it.voice for it in group) == sorted(FESTIVAL_VOICES)
        assert len({it.rate for it in group}) == 3  # the voices of one sentence speak at different rates
    for voice in FESTIVAL_VOICES:
        rates = [it.rate for it in items if it.voice == voice]
        assert sorted(rates) == [150, 150, 175, 175, 200, 200]
    assert bench.plan_items(FESTIVAL_VOICES, (150, 175, 200), count=6, seed=3) == items
    assert {it.sentence for it in bench.plan_items(FESTIVAL_VOICES, (175,), count=6, seed=4)} != set(by_sentence)


def test_plan_keeps_a_clips_face_when_other_voices_are_left_out(bench):
    both = bench.plan_items(("ked_diphone", "kal_diphone"), (175,), sentences=SENTENCES)
    alone = bench.plan_items(("kal_diphone",), (175,), sentences=SENTENCES)
    assert [it for it in both if it.voice == "kal_diphone"] == alone


def test_plan_rejects_non_grammar_sentences_and_unknown_voices(bench):
    with pytest.raises(ValueError, match="please"):
        bench.plan_items(FESTIVAL_VOICES, (175,), sentences=["go up please"])
    with pytest.raises(ValueError, match="unknown festival voice"):
        bench.plan_items(("en-us+m3",), (175,), count=1)


def test_conditions_parse_and_reject_bad_specs(bench):
    conds = bench.parse_conditions("clean,machinery:-10,babble:-5")
    assert [c.name for c in conds] == ["clean", "machinery:-10", "babble:-5"]
    assert conds[1].noise == "machinery" and conds[1].snr_db == -10.0
    for bad in ("", "machinery", "machinery:loud", "machinery:inf", "clean,clean", "nosuchnoise:0"):
        with pytest.raises(ValueError):
            bench.parse_conditions(bad)


def test_wrong_labels_score_zero(bench):
    hyps = list(SENTENCES)
    right = bench.summarise(list(SENTENCES), hyps, [parse(s) for s in hyps])
    assert right["command_accuracy"] == 1.0 and right["wer"] == 0.0
    rotated = list(SENTENCES[1:] + SENTENCES[:1])
    wrong = bench.summarise(rotated, hyps, [parse(s) for s in hyps])
    assert wrong["command_accuracy"] == 0.0 and wrong["wer"] > 0.5
    empty = bench.summarise(list(SENTENCES), ["", "", ""], [None, None, None])
    assert empty == {"n": 3, "command_accuracy": 0.0, "wer": 1.0, "sentence_accuracy": 0.0, "rejected": 3}


# -- the JSGF grammar ---------------------------------------------------------------

def test_jsgf_accepts_every_navir_sentence_and_nothing_else(bench, sphinx):
    text = bench.jsgf_grammar(NAVIR.sentences)
    fsg = sphinx.Decoder(lm=None, loglevel="FATAL").parse_jsgf(text)
    assert all(fsg.accept(s) for s in NAVIR.sentences)
    for outside in ("go up please", "pick up the", "go the home", "move the blue cube in the box", "grab"):
        assert not fsg.accept(outside), outside


def test_jsgf_of_a_subset_leaves_the_rest_out(bench, sphinx):
    fsg = sphinx.Decoder(lm=None, loglevel="FATAL").parse_jsgf(bench.jsgf_grammar(SENTENCES[:2]))
    assert fsg.accept(SENTENCES[0]) and fsg.accept(SENTENCES[1]) and not fsg.accept(SENTENCES[2])


def test_jsgf_refuses_text_it_would_read_as_syntax(bench):
    for bad in ([], ["go <up>"], ["go  up"], ["Go up"], ["go | up"]):
        with pytest.raises(ValueError):
            bench.jsgf_grammar(bad)


# -- end to end ---------------------------------------------------------------------

def _argv(out: Path) -> list[str]:
    argv = ["--model", "video", "--voices", VOICE, "--conditions", "clean,babble:-5", "--out", str(out), "--per-clip"]
    for s in SENTENCES:
        argv += ["--sentence", s]
    return argv


@pytest.fixture(scope="module")
def first_run(bench, sphinx, festival_ready, tmp_path_factory):
    out = tmp_path_factory.mktemp("heldout")
    return out, bench.main(_argv(out))


def test_report_structure(first_run):
    report = first_run[1]
    assert set(report["results"]) == {"video", "pocketsphinx"}
    assert report["conditions"] == ["clean", "babble:-5"]
    for model in report["results"].values():
        assert set(model) == {"clean", "babble:-5"}
        for cond in model.values():
            assert set(cond) == {VOICE, "all"}
            for cell in cond.values():
                assert cell["n"] == 3
                assert 0.0 <= cell["command_accuracy"] <= 1.0 and cell["wer"] >= 0.0
    assert report["clips"]["n"] == 3 and report["clips"]["synthesized"] == 3
    assert report["versions"]["festival"]["voices"] == [VOICE]
    assert report["versions"]["pocketsphinx"].startswith("5.")
    assert len(report["models"]["video"]["sha256"]) == 64
    assert "--model video" in report["command"]
    assert [c["sentence"] for c in report["per_clip"]] == list(SENTENCES)


def test_the_cache_holds_audio_and_lips_of_the_same_length(first_run, bench):
    out, report = first_run
    for clip in report["per_clip"]:
        item = next(it for it in bench.plan_items((VOICE,), bench.DEFAULT_RATES, sentences=SENTENCES)
                    if it.clip_id == clip["id"])
        audio, frames = bench.load_item(out, item)
        spec = bench.CorpusSpec()
        assert frames.shape[1:] == tuple(spec.frame_size)
        assert frames.shape[0] == pytest.approx(audio.size / spec.sample_rate * spec.fps, abs=1.0)


def test_pocketsphinx_gets_clean_festival_speech_right(first_run):
    report = first_run[1]
    hyps = [c["hyps"]["pocketsphinx"]["clean"] for c in report["per_clip"]]
    # Every clip decoded to its own sentence: the right file, in the right order, under the full grammar.
    assert hyps == list(SENTENCES)
    assert report["results"]["pocketsphinx"]["clean"]["all"]["command_accuracy"] == 1.0


def test_a_video_model_scores_the_same_under_any_audio_noise(first_run):
    _, report = first_run
    video = report["results"]["video"]
    assert video["clean"] == video["babble:-5"]
    assert [c["hyps"]["video"]["clean"] for c in report["per_clip"]] == \
           [c["hyps"]["video"]["babble:-5"] for c in report["per_clip"]]


def test_a_rerun_scores_the_files_on_disk(first_run, bench, tmp_path):
    out = tmp_path / "swapped"
    shutil.copytree(first_run[0], out)  # the other tests keep the first run's files
    items = {it.sentence: it for it in bench.plan_items((VOICE,), bench.DEFAULT_RATES, sentences=SENTENCES)}
    a, b = items[SENTENCES[0]], items[SENTENCES[1]]
    # Swap the media of two clips, keeping their labels: the bench must now hear b's words in a's clip.
    for ext in ("wav", "npz"):
        pa, pb = out / f"{a.clip_id}.{ext}", out / f"{b.clip_id}.{ext}"
        tmp = out / f"swap.{ext}"
        pa.rename(tmp), pb.rename(pa), tmp.rename(pb)
    again = bench.main(_argv(out))
    assert again["clips"]["synthesized"] == 0 and again["clips"]["cached"] == 3
    hyps = [c["hyps"]["pocketsphinx"]["clean"] for c in again["per_clip"]]
    assert hyps == [SENTENCES[1], SENTENCES[0], SENTENCES[2]]
    assert again["results"]["pocketsphinx"]["clean"]["all"]["command_accuracy"] == pytest.approx(1 / 3, abs=1e-3)
