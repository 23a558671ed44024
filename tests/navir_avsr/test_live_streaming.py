"""navir listen with a model whose features stream: windows computed while the operator speaks, same results."""

from __future__ import annotations

import pytest

from navir_avsr.live import Heard, ListenSettings, listen
from navir_avsr.live.playback import FileSource
from navir_avsr.model import streaming
from tests.navir_avsr.test_live_listen import write_stream
from tests.navir_avsr.test_streaming import _sliding


class WholeClips:
    """The same recognizer seen without run_part: the loop then decodes each clip whole, at the end."""

    def __init__(self, rec):
        self._rec = rec
        self.features, self.name, self.modality = rec.features, rec.name, rec.modality
        self.needs_audio, self.needs_video = rec.needs_audio, rec.needs_video

    def recognize(self, *a, **k):
        return self._rec.recognize(*a, **k)


@pytest.mark.parametrize("modality", ["av", "audio"])
def test_streamed_windows_give_the_results_of_whole_clips(tmp_path, modality, monkeypatch):
    rec = _sliding(tmp_path, modality, "integer")
    wav, mp4 = write_stream(tmp_path / "s", [("s", 0.5), ("v", 0.6), ("s", 1.0), ("v", 1.8), ("s", 1.0)])
    video = mp4 if modality == "av" else None
    late, early = [], []
    decode = streaming.StreamingDecode.decode

    def spy(self, *a, **k):
        r = decode(self, *a, **k)
        late.append(self.late_windows)
        early.append(self.early_windows)
        return r

    monkeypatch.setattr(streaming.StreamingDecode, "decode", spy)
    settings = ListenSettings(vad="energy")
    streamed = [o for o in listen(FileSource(wav, video), rec, settings) if isinstance(o, Heard)]
    whole = [o for o in listen(FileSource(wav, video), WholeClips(rec), settings) if isinstance(o, Heard)]
    assert len(streamed) == len(whole) == 2
    for a, b in zip(streamed, whole):
        assert (a.sentence, a.score, a.reliable, a.t_start, a.t_end) == (b.sentence, b.score, b.reliable, b.t_start,
                                                                         b.t_end)
    assert late and max(early) > 10  # most windows of the 1.8 s command were computed before its end
    assert max(late) <= 8
