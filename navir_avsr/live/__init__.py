"""Live recognition: a microphone and a webcam (or a recording played as one) in, spoken commands out.

    >>> from navir_avsr import Recognizer
    >>> from navir_avsr.live import DeviceSource, FileSource, listen
    >>> for out in listen(FileSource("stream.wav", "stream.mp4"), Recognizer.load("av")):
    ...     print(out.to_dict())

Modules, in the order a sample goes through them:

* :mod:`.stream`: what sources deliver (timestamped audio chunks, video frames, key presses, lost
  devices) and the two clocks;
* :mod:`.capture` (microphone + camera + key) and :mod:`.playback` (a file played as a live
  stream, the fake capture device of ``navir listen --from``): the sources; :mod:`.sources` opens
  the one an operator names (:func:`open_source`);
* :mod:`.align`: host time to the audio clock, frames to the 25 fps grid, by timestamps;
* :mod:`.timeline`: the recent past of both streams, cut out by time;
* :mod:`.segment`: voice-activity detection, the endpointer, push-to-talk;
* :mod:`.lips`: the per-frame lip crop;
* :mod:`.listen`: the loop, yielding :class:`Heard` and :class:`Notice`.

A :class:`Heard` with ``confirm`` True must not be executed without asking the operator.
"""

from .capture import DeviceSource
from .lips import CROP_MODES, LipCropper
from .listen import MODES, NOTICES, Heard, ListenSettings, Notice, listen
from .playback import FileSource
from .sources import MISSING, SourceError, device_spec, open_source
from .stream import LiveError

__all__ = ["listen", "Heard", "Notice", "ListenSettings", "MODES", "NOTICES", "FileSource", "DeviceSource",
           "LipCropper", "CROP_MODES", "LiveError", "open_source", "device_spec", "SourceError", "MISSING"]
