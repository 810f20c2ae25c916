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
