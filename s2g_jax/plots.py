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


def plot_observation_3d(obs: dict, skeleton: np.ndarray, edges: np.ndarray, path) -> None:
    """The fused point cloud, the 3D seam segments and a skeleton, in one 3D view."""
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
        ax.plot(*x[[a, b]].T, c="k", lw=0.8, label="skeleton" if i == 0 else None)
    ax.set_box_aspect((1.3, 1, 0.6))
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
