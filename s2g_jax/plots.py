"""Pictures shared by the demo and the experiments (matplotlib, written to files)."""

from __future__ import annotations

import numpy as np

SEAM_COLOURS = ("tab:red", "tab:blue", "tab:green")  # overlock, coverstitch, rib


def plot_views_with_seams(views, names, path, max_segments: int = 64) -> None:
    """Each view's garment depth with the OpenCV seam segments drawn over it.

    Args:
        views: rendered `Views` of one world. names: camera names. path: PNG to write.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from s2g_jax.geometry.seam_lines import extract_seam_segments

    k = len(names)
    fig, ax = plt.subplots(1, k, figsize=(4 * k, 3.6))
    for i in range(k):
        d = np.asarray(views.depth[i])
        ax[i].imshow(np.where(np.asarray(views.mask[i]), d, np.nan), cmap="gray_r")
        seg, cat, ok = extract_seam_segments(np.asarray(views.seams[i]), 3, max_segments)
        for s, c in zip(seg[ok], cat[ok], strict=True):
            ax[i].plot(s[:, 0], s[:, 1], color=SEAM_COLOURS[c], lw=1.5)
        ax[i].set_title(names[i])
        ax[i].axis("off")
    fig.suptitle(
        "garment depth with OpenCV seam segments (red overlock, blue coverstitch, green rib)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def plot_observation_3d(
    obs: dict, skeleton: np.ndarray, edges: np.ndarray, path, estimate: np.ndarray | None = None
) -> None:
    """The fused point cloud, the 3D seam segments and a skeleton (V, 3) (the truth),
    with an estimated skeleton (V, 3) over them when one is given, in one 3D view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(8, 6))
    ax = fig.add_subplot(projection="3d")
    p = np.asarray(obs["points"])[np.asarray(obs["point_mask"])]
    ax.scatter(*p[::2].T, s=1, c="0.65", label="points P")
    sm = np.asarray(obs["segment_mask"])
    for i, (s, c) in enumerate(
        zip(np.asarray(obs["segments"])[sm], np.asarray(obs["segment_category"])[sm], strict=True)
    ):
        ax.plot(*s.T, c=SEAM_COLOURS[c], lw=2, label="seam segments S" if i == 0 else None)
    x = np.asarray(skeleton)
    for i, (a, b) in enumerate(np.asarray(edges)):
        ax.plot(*x[[a, b]].T, c="k", lw=0.8, label="skeleton (truth)" if i == 0 else None)
    if estimate is not None:
        x = np.asarray(estimate)
        for i, (a, b) in enumerate(np.asarray(edges)):
            ax.plot(*x[[a, b]].T, c="tab:purple", lw=1.2, label="estimate" if i == 0 else None)
    ax.set_box_aspect((1.3, 1, 0.6))
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


PIPELINE_PANELS = (
    ("views_with_seams.png", "1. four RGB-D views; seam segments found by OpenCV"),
    ("observation_3d.png", "2. fused points P and 3D seams S (Eq. 2-4);\n"
     "Seam-to-Graph + Eq. 13 give the skeleton"),
    ("regions_before_after.png", "3. control regions unfolded onto the platen:\n"
     "SE(2) error of each against the taught goal"),
    ("closed_loop.png", "4. the servo moves the two grippers;\nprint-point error per tick"),
)  # fmt: skip


def _trimmed(img: np.ndarray, pad: int = 4) -> np.ndarray:
    """An image (H, W, C) without its blank (near-white) border."""
    ink = np.any(img[..., :3] < 0.97, axis=-1)
    rows, cols = np.nonzero(ink.any(1))[0], np.nonzero(ink.any(0))[0]
    if rows.size == 0:
        return img
    r0, r1 = max(rows[0] - pad, 0), rows[-1] + pad + 1
    c0, c1 = max(cols[0] - pad, 0), cols[-1] + pad + 1
    return img[r0:r1, c0:c1]


def plot_pipeline(folder, path) -> None:
    """One picture of the whole pipeline, tiled from the demo's own pictures in
    ``folder`` (`PIPELINE_PANELS`), written to ``path``.

    Raises FileNotFoundError naming the pictures that are missing (run the demo with
    plots and the simulated parts first).
    """
    import pathlib

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = pathlib.Path(folder)
    missing = [n for n, _ in PIPELINE_PANELS if not (folder / n).is_file()]
    if missing:
        raise FileNotFoundError(f"{folder} lacks {', '.join(missing)}: run the demo with plots")
    fig = plt.figure(figsize=(16, 8.5))
    grid = fig.add_gridspec(2, 3, height_ratios=(0.7, 1), width_ratios=(1, 1.6, 0.9))
    slots = (grid[0, :], grid[1, 0], grid[1, 1], grid[1, 2])
    for slot, (name, caption) in zip(slots, PIPELINE_PANELS, strict=True):
        ax = fig.add_subplot(slot)
        ax.imshow(_trimmed(plt.imread(folder / name)))
        ax.set_title(caption, fontsize=11, loc="left")
        ax.axis("off")
    fig.suptitle("s2g_jax demo: observe -> estimate -> servo (one simulated run)", fontsize=13)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
