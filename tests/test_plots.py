"""The demo's one-picture summary: tiled from its panels, refused when one is missing."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest

from s2g_jax.plots import PIPELINE_PANELS, _trimmed, plot_pipeline


def _write_panel(path, colour):
    img = np.ones((40, 60, 3))
    img[10:30, 20:50] = colour  # a coloured block on a white page
    plt.imsave(path, img)


def test_pipeline_picture_holds_every_panel(tmp_path):
    colours = [(1, 0, 0), (0, 0.6, 0), (0, 0, 1), (0.5, 0, 0.5)]
    for (name, _), c in zip(PIPELINE_PANELS, colours, strict=True):
        _write_panel(tmp_path / name, c)
    out = tmp_path / "pipeline.png"
    plot_pipeline(tmp_path, out)
    img = plt.imread(out)[..., :3]
    for c in colours:  # each panel's colour shows up in the tiled picture
        assert np.any(np.all(np.abs(img - np.array(c)) < 0.05, axis=-1)), c


def test_pipeline_picture_names_what_is_missing(tmp_path):
    _write_panel(tmp_path / PIPELINE_PANELS[0][0], (1, 0, 0))
    with pytest.raises(FileNotFoundError, match=r"closed_loop\.png"):
        plot_pipeline(tmp_path, tmp_path / "pipeline.png")
    assert not (tmp_path / "pipeline.png").exists()


def test_trimmed_cuts_the_white_border_only():
    img = np.ones((50, 70, 3))
    img[12:20, 30:41] = 0.0
    got = _trimmed(img, pad=2)
    assert got.shape[:2] == (8 + 4, 11 + 4)
    assert np.all(got[2:-2, 2:-2] == 0.0)
    blank = np.ones((5, 5, 3))
    assert _trimmed(blank).shape == blank.shape


def _red_columns(frame) -> float:
    rgb = np.asarray(frame.convert("RGB")).astype(int)
    red = (rgb[..., 0] > 200) & (rgb[..., 1] < 90) & (rgb[..., 2] < 90)
    return float(np.nonzero(red)[1].mean())


def test_alignment_gif_has_a_frame_per_tick_and_shows_the_marks_move(tmp_path):
    from PIL import Image

    from s2g_jax.plots import write_alignment_gif

    square = np.array([[-0.2, -0.1, 0.0], [0.2, -0.1, 0.0], [-0.2, 0.1, 0.0], [0.2, 0.1, 0.0]])
    shift = np.array([0.1, 0.0, 0.0])
    x = np.stack([square + t * shift for t in range(3)])  # (T, N, 3)
    marks = np.stack([square[:2] * 0.5 + t * shift for t in range(3)])  # (T, K, 3)
    path = tmp_path / "a.gif"
    n = write_alignment_gif(x, [[0, 1, 2], [1, 3, 2]], marks, marks[-1], np.ones(3) * 0.01, path)
    im = Image.open(path)
    assert n == im.n_frames == 3
    assert im.info["duration"] == 500 and im.info["loop"] == 0
    cols = []
    for t in range(3):
        im.seek(t)
        cols.append(_red_columns(im))
    assert cols[0] < cols[1] < cols[2], cols  # the red print marks move right, tick by tick


def test_alignment_gif_refuses_mismatched_ticks(tmp_path):
    from s2g_jax.plots import write_alignment_gif

    x = np.zeros((3, 4, 3))
    with pytest.raises(ValueError, match="same T"):
        write_alignment_gif(x, [[0, 1, 2]], np.zeros((2, 2, 3)), np.zeros((2, 3)), np.ones(3),
                            tmp_path / "a.gif")  # fmt: skip
    assert not (tmp_path / "a.gif").exists()
