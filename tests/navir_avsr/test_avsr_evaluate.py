"""evaluate(): WER and command-accuracy arithmetic on a fake recognizer and a fake corpus; report layout."""

from dataclasses import dataclass

import numpy as np
import pytest

from navir_avsr.lang.grammar import parse
from navir_avsr.media.clip import Clip
from navir_avsr.model.recognizer import RecognitionError
from navir_avsr.training.evaluate import evaluate, sample_items, score
from navir_avsr.training.report import markdown_table, paper_table, plot_snr_curves, snr_curves_figure


@dataclass
class Item:
    clip_id: str
    sentence: str


class FakeCorpus:
    def __init__(self, sentences):
        self._items = [Item(f"c{i}", s) for i, s in enumerate(sentences)]

    def items(self, split="unseen", protocol="unseen"):
        return self._items

    def load(self, item):
        t = np.arange(16000) / 16000
        return Clip(audio=(0.1 * np.sin(2 * np.pi * 200 * t)).astype(np.float32), sample_rate=16000,
                    frames=np.zeros((25, 44, 88), np.uint8), fps=25.0, sentence=item.sentence, words=(), speaker="s")


@dataclass
class R:
    sentence: str
    command: object
    fallback: str | None = None


class FakeRecognizer:
    """Answers from a script keyed by call order (it never sees the reference)."""

    def __init__(self, answers):
        self.answers = list(answers)
        self.calls = []

    def recognize(self, audio, sample_rate, frames):
        self.calls.append((audio.copy(), sample_rate, frames.shape))
        a = self.answers.pop(0)
        if a is None:
            raise RecognitionError("refused")
        return R(a, parse(a))


REFS = ["grab the mouse", "pick up the mouse", "put the green cube in the box", "go to home"]


def test_score_arithmetic():
    # one substitution over 6 reference words; an empty hypothesis deletes every word
    s = score(["grab the mouse", "go to home"], ["grab the battery", "go to home"], [False, True])
    assert s.wer == pytest.approx(1 / 6) and s.command_accuracy == 0.5 and s.sentence_accuracy == 0.5
    s = score(["grab the mouse"], [""], [False])
    assert s.wer == 1.0 and s.errors == 3
    with pytest.raises(ValueError):
        score([], [], [])


def test_evaluate_on_a_fake_recognizer():
    corpus = FakeCorpus(REFS)
    # right; a synonym (same command; 'pick up' -> 'grab' is 1 substitution + 1 deletion);
    # a wrong object (1 substitution); refused (all 3 words deleted)
    rec = FakeRecognizer(["grab the mouse", "grab the mouse", "put the blue cube in the box", None])
    out = evaluate(rec, corpus, snr_db=None)
    assert out["n"] == 4 and out["rejected"] == 1
    assert out["command_accuracy"] == pytest.approx(2 / 4)
    assert out["sentence_accuracy"] == pytest.approx(1 / 4)
    words = 3 + 4 + 7 + 3
    errors = 0 + 2 + 1 + 3
    assert out["words"] == words and out["wer"] == pytest.approx(errors / words)


def test_evaluate_mixes_seeded_test_noise():
    corpus = FakeCorpus(REFS[:2])
    a = FakeRecognizer(["grab the mouse"] * 2)
    b = FakeRecognizer(["grab the mouse"] * 2)
    evaluate(a, corpus, snr_db=-10.0, seed=1)
    evaluate(b, corpus, snr_db=-10.0, seed=1)
    clean = corpus.load(corpus.items()[0]).audio
    assert not np.allclose(a.calls[0][0], clean)  # noise was mixed in
    np.testing.assert_array_equal(a.calls[0][0], b.calls[0][0])  # the same noise for the same seed


def test_sample_items_is_seeded_and_without_replacement():
    items = list(range(100))
    s = sample_items(items, 10, seed=3)
    assert s == sample_items(items, 10, seed=3) and len(set(s)) == 10 and s == sorted(s)
    assert sample_items(items, None) == items


def test_report_table_marks_missing_models_not_trained():
    r = {"wer": 0.01, "command_accuracy": 0.99}
    md = markdown_table({"av_noisy": {"qat": {"clean": r, "noisy": r}}})
    lines = md.splitlines()
    assert len(lines) == 2 + 5
    av = next(line for line in lines if line.startswith("| Noisy audio + video"))
    assert av.count("not trained") == 4 and av.count("1.0 | 99.0") == 2
    assert next(line for line in lines if line.startswith("| Video")).count("not trained") == 8
    assert "98.6" in paper_table()


def test_snr_curves_figure_plots_each_curve_in_percent_sorted_by_snr():
    curves = {"av": [(0, 1.0), (-20, 0.5), (-10, 0.75)], "video (no audio: flat)": [(-20, 0.9), (0, 0.9)]}
    fig = snr_curves_figure(curves, title="T", ylabel="Y (%)")
    (ax,) = fig.axes
    lines = ax.get_lines()
    assert [line.get_label() for line in lines] == list(curves)
    assert list(lines[0].get_xdata()) == [-20, -10, 0] and list(lines[0].get_ydata()) == [50.0, 75.0, 100.0]
    assert list(lines[1].get_xdata()) == [-20, 0] and list(lines[1].get_ydata()) == [90.0, 90.0]
    assert lines[0].get_color() != lines[1].get_color()
    assert [t.get_text() for t in ax.get_legend().get_texts()] == list(curves)
    assert ax.get_title(loc="left") == "T" and ax.get_ylabel() == "Y (%)" and ax.get_xlabel() == "SNR (dB)"
    lo, hi = ax.get_xlim()
    assert lo < -20 and hi > 10  # at least -20..+10 dB, the end points inside the frame
    assert list(ax.get_xticks()) == [-20, -15, -10, -5, 0, 5, 10]
    wide = snr_curves_figure({"a": [(-30, 0.1), (20, 0.2)]}).axes[0]
    assert wide.get_xticks()[0] == -30 and wide.get_xticks()[-1] == 20
    assert wide.get_title(loc="left").startswith("Command accuracy vs SNR")


def test_plot_snr_curves_writes_the_same_png_for_the_same_curves(tmp_path):
    curves = {"av": [(-20, 0.5), (0, 1.0)], "video": [(-20, 0.9), (0, 0.9)]}
    p = plot_snr_curves(curves, tmp_path / "sub" / "c.png")
    assert p == tmp_path / "sub" / "c.png"
    data = p.read_bytes()
    assert data.startswith(b"\x89PNG") and b"Software" not in data  # no version stamp in the file
    assert plot_snr_curves(curves, tmp_path / "d.png").read_bytes() == data
    assert plot_snr_curves({"av": [(-20, 0.4), (0, 1.0)]}, tmp_path / "e.png").read_bytes() != data
