"""Opening what a listener hears, as an operator names it: a recording played as live, or the devices.

Every front end that listens (``navir listen``, ``navir run --listen``) opens its stream with
:func:`open_source`, so the same names give the same stream and the same errors everywhere:

* a **recording** (``path``, with an optional ``video`` beside it): a
  :class:`~navir_avsr.live.playback.FileSource`, as fast as it is consumed or, with ``realtime``, at
  its own pace; push-to-talk ``keys`` need ``realtime`` (nobody presses a key as fast as a file plays);
* the **devices** (no ``path``): a :class:`~navir_avsr.live.capture.DeviceSource` over the
  microphone and, unless ``camera`` is None, the camera.

What cannot be opened raises :class:`SourceError`, whose ``missing`` tells a caller what to
suggest (another device, an installation, a recording) without reading the message.
"""

from __future__ import annotations

import os
from typing import TextIO

from .stream import LiveError, Source

__all__ = ["open_source", "device_spec", "SourceError", "MISSING"]

#: What a :class:`SourceError` may name as missing.
MISSING: tuple[str, ...] = ("microphone", "camera", "sounddevice")


class SourceError(LiveError):
    """A stream that cannot be opened.

    Attributes:
        missing: ``"microphone"`` (none, or none that takes mono input), ``"camera"`` (it does not
            open or gives no frame), ``"sounddevice"`` (the library or PortAudio is not installed),
            or None: a recording that cannot be played, or options that do not go together.
    """

    def __init__(self, message: str, missing: str | None = None) -> None:
        if missing is not None and missing not in MISSING:
            raise ValueError(f"missing must be one of {MISSING} or None, got {missing!r}")
        super().__init__(message)
        self.missing = missing


def device_spec(name: int | str | None) -> int | str | None:
    """A device as an operator types it: a whole number (``"2"``, ``"-1"``) is an index, anything else a name
    (a microphone's, which sounddevice matches by substring) or a camera's device path; None stays None."""
    if name is None or isinstance(name, int):
        return name
    text = str(name).strip()
    return int(text) if text.lstrip("-").isdigit() else text


def open_source(path: str | os.PathLike | None = None, video: str | os.PathLike | None = None, *,
                realtime: bool = False, keys: TextIO | None = None, device: int | str | None = None,
                camera: int | str | None = 0) -> Source:
    """The stream to listen to (module docstring); nothing is captured or read until it is iterated.

    Args:
        path: a recording (WAV or any sound file, or a video with a sound track) played as a live
            stream; None: the microphone and the camera.
        video: with ``path``: the video of the face or the lips beside it (default: ``path``'s own
            picture, if it has one).
        realtime: with ``path``: deliver at the recording's own pace (devices always do).
        keys: a text stream whose lines are push-to-talk presses (``sys.stdin``); None: no key.
        device: the microphone (:func:`device_spec`; None: the system's default input).
        camera: the camera (:func:`device_spec`); None: no camera, for a model that reads no lips.

    Raises:
        SourceError: a missing or unreadable recording, ``keys`` with a recording not played in
            ``realtime``, ``video`` or ``realtime`` without a recording, or a device that is not
            there (``missing`` says which).
    """
    if path is not None:
        from .playback import FileSource

        try:
            return FileSource(path, video, realtime=realtime, keys=keys)
        except LiveError as exc:
            raise SourceError(str(exc)) from exc
    if video is not None or realtime:
        raise SourceError("a video and a real-time replay go with a recording; the devices are live already")
    from navir_avsr.data.record import RecordingError, import_sounddevice

    from .capture import DeviceSource

    try:
        sounddevice = import_sounddevice()
    except RecordingError as exc:
        raise SourceError(f"no microphone found: {exc}", "sounddevice") from None
    try:
        return DeviceSource(device=device_spec(device), camera=device_spec(camera), keys=keys,
                            sounddevice=sounddevice)
    except RecordingError as exc:
        msg = str(exc)
        # DeviceSource opens the microphone first; only the camera's failure says "no camera".
        raise SourceError(msg, "camera" if msg.startswith("no camera") else "microphone") from None
