import cv2
import numpy as np
import pytest

from lemo_phys.prepare.capture import open_capture
from tests.prepare.helpers import setup, write_plain


def test_colour_decoded_at_half_size(tmp_path):
    _, cal, _, depth, _ = setup()
    folder = write_plain(tmp_path / "raw", cal, depth, n=1)
    cw, ch = cal.color.size
    rng = np.random.default_rng(0)
    image = cv2.GaussianBlur(rng.integers(0, 255, (ch, cw, 3), dtype=np.uint8), (9, 9), 3)
    image[:, : cw // 3] = (0, 0, 255)  # BGR red on the left third
    cv2.imwrite(str(folder / "color" / "000000.png"), image)
    capture = open_capture(folder)
    full = capture.read_color(0)
    half = capture.read_color(0, reduce=2)
    assert half.shape == (-(-ch // 2), -(-cw // 2), 3)
    assert tuple(half[0, 0]) == (255, 0, 0)  # RGB
    expected = cv2.resize(full, (half.shape[1], half.shape[0]), interpolation=cv2.INTER_AREA)
    assert np.abs(half.astype(int) - expected.astype(int)).mean() < 8
    with pytest.raises(ValueError):
        capture.read_color(0, reduce=3)


def test_mirrored_capture_is_unmirrored_at_half_size(tmp_path):
    import json

    _, cal, _, depth, _ = setup()
    folder = write_plain(tmp_path / "raw", cal, depth, n=1)
    meta = json.loads((folder / "intrinsics.json").read_text())
    (folder / "intrinsics.json").write_text(json.dumps({**meta, "mirrored": True}))
    cw, ch = cal.color.size
    image = np.zeros((ch, cw, 3), np.uint8)
    image[:, : cw // 4] = 255  # stored on the left: really on the right
    cv2.imwrite(str(folder / "color" / "000000.png"), image)
    half = open_capture(folder).read_color(0, reduce=2)
    assert half[:, -2].min() == 255 and half[:, 1].max() == 0
