"""Where the print sits, predicted from the skeleton: a linear model fitted in simulation.

Beyond the paper. Its servo aligns seam vertices and takes the print along; in the
simulated cell the print area shifts against the seams when the hem is dragged
over the board, so exact skeleton alignment can leave the print 1-2 cm off. This
module learns that shift: in the frame where a state's anchor vertices (e.g. the
board regions) lie best on the reference skeleton (2D Kabsch, unfolded onto the
platen), the print marks' offsets from the reference marks are a ridge-regressed
linear function of the anchor vertices' offsets. The servo can then observe
"predicted marks" from its estimate and servo them onto the taught marks
(`closed_loop.TrialConfig.print_model`).

    >>> model = fit_print_model(skeletons, marks, ref_skeleton, ref_marks, ids, Platen())
    >>> marks_xy = predict_marks(model, estimate, Platen())        # (4, 2)
"""

from __future__ import annotations

import io

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax import _struct as struct
from s2g_jax._checks import check_shape
from s2g_jax._io import read_npz, write_atomic
from s2g_jax.geometry.kabsch import kabsch_2d
from s2g_jax.geometry.platen import Platen, unfold_to_platen


@struct.dataclass
class PrintModel:
    """A linear print-from-skeleton model (all traced; M anchor vertices, K marks).

    Attributes:
        anchor_ids: (M,) int skeleton vertices that fix the frame and feed the model.
        ref_skeleton: (M, 2) the anchors on the reference skeleton, unfolded (m).
        ref_marks: (K, 2) the reference marks, xy (m).
        x_mean: (2M,) mean anchor offset of the fitting states (m).
        y_mean: (2K,) mean mark offset of the fitting states (m).
        weights: (2M, 2K) ridge regression from anchor offsets to mark offsets.
    """

    anchor_ids: jax.Array
    ref_skeleton: jax.Array
    ref_marks: jax.Array
    x_mean: jax.Array
    y_mean: jax.Array
    weights: jax.Array


_FIELDS = ("anchor_ids", "ref_skeleton", "ref_marks", "x_mean", "y_mean", "weights")


def _frame(anchors: jax.Array, ref: jax.Array):
    """Rigid fit (R, t) of ``anchors`` (M, 2) onto ``ref`` and the fit's flag."""
    fit = kabsch_2d(anchors, ref)
    return fit.R, fit.t, fit.valid


def predict_marks(model: PrintModel, skeleton: jax.Array, platen: Platen) -> jax.Array:
    """(K, 2) predicted print marks in the platen plane (m) of one skeleton (V, 3).

    The anchors are unfolded onto the platen and fitted onto the reference anchors;
    in that frame the marks are ``ref_marks + y_mean + (offsets - x_mean) @ weights``,
    mapped back by the inverse fit. A degenerate anchor set (no spread: the anchors
    collapsed onto one point) or a non-finite skeleton gives NaN marks, which the
    servo reads as an invalid estimate (no motion).

    Example:
        >>> predict_marks(model, tshirt_skeleton("M").template, Platen()).shape
        (4, 2)
    """
    check_shape("skeleton", skeleton, (None, 3))
    a = unfold_to_platen(skeleton, platen)[model.anchor_ids]
    R, t, valid = _frame(a, model.ref_skeleton)
    x = ((a @ R.T + t) - model.ref_skeleton).reshape(-1)
    y = model.y_mean + (x - model.x_mean) @ model.weights
    marks = model.ref_marks + y.reshape(model.ref_marks.shape)
    return jnp.where(valid, (marks - t) @ R, jnp.nan)  # the inverse of p -> R p + t


def _offsets(skeletons, marks, ref_skeleton, ref_marks, ids, platen):
    """Per state: anchor offsets (N, 2M) and mark offsets (N, 2K) in the reference
    frame, float64 (numpy). The frame is `kabsch_2d`'s (what `predict_marks` uses) to
    float32 rounding; it is computed in float64 here because the offsets never span
    their own rigid motions, and float32 rounding in those 3 directions would make
    the regression ill-conditioned at a small ridge."""
    unf = jax.vmap(lambda s: unfold_to_platen(s, platen))(jnp.asarray(skeletons, jnp.float32))
    a = np.asarray(unf, np.float64)[:, ids]
    ref_a = np.asarray(ref_skeleton, np.float64)
    xs, ys = [], []
    for ai, mi in zip(a, np.asarray(marks, np.float64)[..., :2], strict=True):
        pc, qc = ai.mean(0), ref_a.mean(0)
        u, _, vt = np.linalg.svd((ai - pc).T @ (ref_a - qc))
        d = np.sign(np.linalg.det(vt.T @ u.T))
        R = vt.T @ np.diag([1.0, d]) @ u.T
        t = qc - R @ pc
        xs.append((ai @ R.T + t - ref_a).ravel())
        ys.append((mi @ R.T + t - ref_marks).ravel())
    return np.asarray(xs), np.asarray(ys)


def fit_print_model(
    skeletons: np.ndarray,
    marks: np.ndarray,
    ref_skeleton: np.ndarray,
    ref_marks: np.ndarray,
    anchor_ids: np.ndarray,
    platen: Platen,
    ridge: float = 1e-4,
) -> PrintModel:
    """Fit a `PrintModel` on N states (float64 ridge regression, numpy).

    Args:
        skeletons: (N, V, 3) true skeletons of the fitting states (m).
        marks: (N, K, 3) their print marks (m).
        ref_skeleton: (V, 3) the reference (taught) skeleton.
        ref_marks: (K, 3) the reference marks.
        anchor_ids: (M,) int, M >= 2, the vertices that fix the frame and feed the model.
        platen: the board the skeletons are unfolded onto.
        ridge: () >= 0, the ridge penalty on the weights (m^2 scale); with 0 the
            minimum-norm least-squares weights.

    Raises:
        ValueError: wrong shapes, fewer than 2 states or anchors, non-finite input, or
            a negative ``ridge``.
    """
    skeletons, marks = np.asarray(skeletons, np.float64), np.asarray(marks, np.float64)
    ids = np.asarray(anchor_ids, np.int64).ravel()
    if skeletons.ndim != 3 or skeletons.shape[2] != 3 or marks.ndim != 3 or marks.shape[2] != 3:
        raise ValueError(
            f"skeletons (N, V, 3) and marks (N, K, 3), got {skeletons.shape} and {marks.shape}"
        )
    if len(skeletons) != len(marks) or len(skeletons) < 2:
        raise ValueError(
            f"need N >= 2 states with marks each, got {len(skeletons)} and {len(marks)}"
        )
    if ids.size < 2 or ids.min() < 0 or ids.max() >= skeletons.shape[1]:
        raise ValueError(f"anchor_ids must name >= 2 of the {skeletons.shape[1]} vertices")
    if not (np.isfinite(skeletons).all() and np.isfinite(marks).all()):
        raise ValueError("skeletons and marks must be finite")
    if not ridge >= 0:
        raise ValueError(f"ridge must be >= 0, got {ridge}")
    ref_a = np.asarray(unfold_to_platen(jnp.asarray(ref_skeleton, jnp.float32), platen))[ids]
    ref_m = np.asarray(ref_marks, np.float64)[:, :2]
    x, y = _offsets(skeletons, marks, ref_a, ref_m, ids, platen)
    xm, ym = x.mean(0), y.mean(0)
    xc = x - xm
    # Least squares on the stacked system [xc; sqrt(ridge) I] w = [y - ym; 0]: the
    # in-frame offsets never span their own rigid motions (3 directions), so with no
    # ridge the normal equations are singular and this gives the minimum-norm weights.
    a = np.concatenate([xc, np.sqrt(ridge) * np.eye(xc.shape[1])])
    b = np.concatenate([y - ym, np.zeros((xc.shape[1], y.shape[1]))])
    w = np.linalg.lstsq(a, b, rcond=None)[0]
    f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    return PrintModel(jnp.asarray(ids, jnp.int32), f32(ref_a), f32(ref_m), f32(xm), f32(ym), f32(w))


def save_print_model(path: str, model: PrintModel, **meta) -> None:
    """Write ``model`` to ``path`` (.npz), atomically; ``meta`` values go in as arrays."""
    buf = io.BytesIO()
    arrays = {k: np.asarray(getattr(model, k)) for k in _FIELDS}
    np.savez(buf, **arrays, **{f"meta_{k}": np.asarray(v) for k, v in meta.items()})
    write_atomic(path, buf.getvalue())


def _meta(data: dict) -> dict:
    return {k.removeprefix("meta_"): v.item() for k, v in data.items() if k.startswith("meta_")}


def print_model_meta(path: str) -> dict:
    """The ``meta`` values `save_print_model` wrote with the model at ``path`` (what
    it was fitted on: garment, mesh spacing, seed, ...), as Python scalars."""
    return _meta(read_npz(path))


def print_model_mismatch(meta: dict, **setup) -> str:
    """How the setup a model was fitted on (``meta``, from `print_model_meta`) differs
    from ``setup`` (e.g. ``garment="M-short", spacing=0.04, ticks=40``): "" when every
    given value matches, else a sentence naming each one that does not (a value the
    file does not record counts as a mismatch).

    >>> print_model_mismatch({"garment": "M-short", "spacing": 0.04}, garment="M-long")
    'fitted on garment M-short, not M-long'
    """
    off = [f"{k} {meta.get(k, 'not recorded')}, not {v}" for k, v in setup.items()
           if meta.get(k) != v]  # fmt: skip
    return f"fitted on {', '.join(off)}" if off else ""


def load_print_model(path: str, **setup) -> PrintModel:
    """Read a model written by `save_print_model`; with ``setup`` (e.g.
    ``garment="M-short", spacing=0.04``) also check that it was fitted on that setup
    (`print_model_mismatch` of its meta).

    Raises:
        ValueError: the file is not an .npz archive, or not such a model (missing or
            inconsistent arrays), or it was fitted on another setup. FileNotFoundError:
            no file.
    """
    data = read_npz(path)
    off = print_model_mismatch(_meta(data), **setup)
    if off:
        raise ValueError(f"{path} does not fit this setup: {off}")
    missing = [k for k in _FIELDS if k not in data]
    if missing:
        raise ValueError(f"{path}: not a print model (no {', '.join(missing)})")
    arrays = {k: data[k] for k in _FIELDS}
    m, k = len(arrays["anchor_ids"]), len(arrays["ref_marks"])
    shapes = {"ref_skeleton": (m, 2), "ref_marks": (k, 2), "x_mean": (2 * m,),
              "y_mean": (2 * k,), "weights": (2 * m, 2 * k)}  # fmt: skip
    for name, shape in shapes.items():
        if arrays[name].shape != shape or not np.isfinite(arrays[name]).all():
            raise ValueError(
                f"{path}: {name} should be finite with shape {shape}, got {arrays[name].shape}"
            )
    ids = jnp.asarray(arrays.pop("anchor_ids"), jnp.int32)
    return PrintModel(ids, **{n: jnp.asarray(v, jnp.float32) for n, v in arrays.items()})
