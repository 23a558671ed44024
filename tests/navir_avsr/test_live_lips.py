"""navir_avsr.live.lips: the per-frame lip crop with the GRID reader's Haar detector."""

import numpy as np
import pytest

from navir_avsr.data.lipcrop import MOUTH_BOX, crop_lips, is_lip_crop
from navir_avsr.live.lips import LipCropper
from navir_avsr.media.spec import LIP_SHAPE
from tests.fixtures_grid import draw_face


def _mouth_row_col(crop: np.ndarray) -> tuple[float, float]:
    """Centre of the darkest blob (the drawn mouth's interior) in a lip crop."""
    ys, xs = np.nonzero(crop <= np.percentile(crop, 3))
    return float(ys.mean()) / crop.shape[0], float(xs.mean()) / crop.shape[1]


def test_the_crop_follows_a_real_face_detected_by_the_haar_cascade_as_it_moves():
    cropper = LipCropper("auto")
    centres = []
    for i in range(40):
        dx = 40 * i / 39  # the head slides 40 px to the right over the clip
        crop, face = cropper(draw_face(288, 360, 0.8, dx=dx))
        assert crop.shape == LIP_SHAPE and crop.dtype == np.uint8
        centres.append(_mouth_row_col(crop))
        assert face
    assert cropper.mode == "face"
    rows, cols = np.array(centres).T
    # The mouth stays in the middle of the crop while the head moves (a fixed crop would lose it).
    assert np.all(np.abs(cols - 0.5) < 0.12) and np.all(np.abs(rows - 0.5) < 0.2)


def test_same_geometry_as_the_whole_clip_cropper():
    frames = np.stack([draw_face(288, 360, 0.5) for _ in range(10)])
    whole, meta = crop_lips(frames)
    cropper = LipCropper("face")
    live = [cropper(f)[0] for f in frames]
    assert meta["lip_crop"] == "haar"
    assert np.abs(live[-1].astype(int) - whole[-1].astype(int)).mean() < 6  # the same mouth, the same framing


def test_a_face_that_leaves_the_picture_is_reported_and_found_again():
    cropper = LipCropper("face", detect_every=5, lost_after=15)
    seen = [cropper(draw_face(288, 360, 0.5))[1] for _ in range(10)]
    empty = np.full((288, 360), 90, np.uint8)
    gone = [cropper(empty)[1] for _ in range(31)]
    back = [cropper(draw_face(288, 360, 0.5))[1] for _ in range(10)]
    assert all(seen)
    assert not any(gone[15:]) and all(gone[:5])  # gone after lost_after frames without a detection
    assert back == [False] * 4 + [True] * 6  # found at the next detection (frame 45)


def test_a_stray_box_does_not_pull_the_crop_away_while_the_face_is_tracked():
    boxes = iter([[100, 50, 160, 160]] * 5 + [[0, 200, 160, 160]] + [[100, 50, 160, 160]] * 10)
    cropper = LipCropper("face", detect_every=1, detector=lambda g: np.array([next(boxes)], float))
    img = np.tile(np.arange(360, dtype=np.uint8), (288, 1))  # brightness encodes the column
    cols = [float(cropper(img)[0].mean()) for _ in range(16)]
    mouth_x = 100 + MOUTH_BOX["cx"] * 160
    assert all(c == pytest.approx(mouth_x, abs=3) for c in cols)  # the stray box at x=0 was ignored


def test_lip_crop_video_is_only_resized_and_counts_as_a_face():
    cropper = LipCropper("auto")
    f = np.random.default_rng(0).integers(0, 256, LIP_SHAPE, dtype=np.uint8)
    crop, face = cropper(f)
    assert cropper.mode == "lips" and face and np.array_equal(crop, f)
    big = LipCropper("lips")(np.repeat(np.repeat(f, 2, 0), 2, 1)[..., None].repeat(3, 2))[0]
    assert big.shape == LIP_SHAPE and np.abs(big.astype(int) - f).max() <= 1
    assert is_lip_crop((88, 176)) and not is_lip_crop((89, 176)) and not is_lip_crop((480, 640, 3))
    with pytest.raises(ValueError, match="mode"):
        LipCropper("mediapipe")
    with pytest.raises(ValueError, match="uint8"):
        LipCropper("lips")(np.zeros((44, 88), np.float32))
