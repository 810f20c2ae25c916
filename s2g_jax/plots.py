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
    from matplotlib.collections import LineCollection

    from s2g_jax.geometry.seam_lines import extract_seam_segments

    k = len(names)
    fig, ax = plt.subplots(1, k, figsize=(4 * k, 3.6))
    for i in range(k):
        d = np.asarray(views.depth[i])
        ax[i].imshow(np.where(np.asarray(views.mask[i]), d, np.nan), cmap="gray_r")
        seg, cat, ok = extract_seam_segments(np.asarray(views.seams[i]), 3, max_segments)
        colours = [SEAM_COLOURS[c] for c in cat[ok]]  # one artist for all of a view's
        ax[i].add_collection(LineCollection(seg[ok][:, :, :2], colors=colours, lw=1.5))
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
    add_skeleton_3d(ax, skeleton, edges, c="k", lw=0.8, label="skeleton (truth)")
    if estimate is not None:
        add_skeleton_3d(ax, estimate, edges, c="tab:purple", lw=1.2, label="estimate")
    ax.set_box_aspect((1.3, 1, 0.6))
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def add_skeleton_3d(ax, x: np.ndarray, edges: np.ndarray, c, lw: float, label: str) -> None:
    """Draw a skeleton (V, 3) with edges (E, 2) on a 3D axes as one line collection
    (one artist: a line per edge took ~10 ms each to draw)."""
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    ax.add_collection3d(Line3DCollection(np.asarray(x)[np.asarray(edges)], colors=c, lw=lw,
                                         label=label))  # fmt: skip


def write_alignment_gif(
    x: np.ndarray,
    faces: np.ndarray,
    features: np.ndarray,
    goal: np.ndarray,
    rmse: np.ndarray,
    path,
    fps: float = 2.0,
    board_half: tuple[float, float] = (0.29, 0.14),
) -> int:
    """An animation of a closed-loop run seen from above: the mesh (x (T, N, 3), faces
    (F, 3)), the print points (T, K, 3) against their goal (K, 3) and the feature RMSE
    (T,) in m, one frame per tick, written as a looping GIF to ``path``. Returns the
    number of frames.

    Each frame is drawn once, by updating the artists of one figure (matplotlib's
    animation writer drew every frame two or three times and rebuilt the axes), and
    the mesh is one line broken by NaNs rather than an artist or path per edge.

    Example:
        >>> write_alignment_gif(rec.x, rec.faces, rec.features, rec.desired_features,
        ...                     rec.rmse, "outputs/demo/alignment.gif")
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    x, features, rmse = np.asarray(x), np.asarray(features), np.asarray(rmse)
    if x.ndim != 3 or features.ndim != 3 or len(x) == 0 or not len(x) == len(features) == len(rmse):
        raise ValueError(
            f"need x (T, N, 3), features (T, K, 3) and rmse (T,) with the same T >= 1, got "
            f"{x.shape}, {features.shape}, {rmse.shape}"
        )
    f = np.asarray(faces)
    pairs = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    edges = np.unique(pairs, axis=0)  # each mesh edge once
    fig, ax = plt.subplots(figsize=(6, 4))
    hx, hy = board_half
    ax.add_patch(plt.Rectangle((-hx, -hy), 2 * hx, 2 * hy, fill=False, ec="k"))
    (mesh,) = ax.plot([], [], lw=0.3, c="0.6")  # every edge in one NaN-broken line
    ax.plot(*np.asarray(goal)[:, :2].T, "go", mfc="none", ms=9, label="goal")
    (marks,) = ax.plot([], [], "r+", ms=9, label="print points")
    title = ax.set_title(" ")
    ax.set_aspect("equal")
    ax.set_xlim(-0.6, 0.45)
    ax.set_ylim(-0.4, 0.4)
    ax.legend(loc="upper right", fontsize=7)
    frames, gaps = [], np.full((len(edges), 1, 2), np.nan)
    for t in range(len(x)):
        ends = x[t][edges][:, :, :2]  # (E, 2, 2)
        mesh.set_data(*np.concatenate([ends, gaps], 1).reshape(-1, 2).T)
        marks.set_data(*features[t][:, :2].T)
        title.set_text(f"tick {t}: feature RMSE {rmse[t] * 1000:.1f} mm")
        fig.canvas.draw()
        rgb = Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3])
        # a line drawing needs few colours; PIL's default median cut took 40 ms a frame
        frames.append(rgb.quantize(64, Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE))
    plt.close(fig)
    frames[0].save(path, save_all=True, append_images=frames[1:],
                   duration=int(1000 / fps), loop=0)  # fmt: skip
    return len(frames)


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
