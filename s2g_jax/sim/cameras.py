"""The cell's four RGB-D cameras and their sensor model (noise, holes, calibration error).

Placement follows the paper's cell in spirit: two D455-like cameras look at the board
from either long side, a D435i-like one from the neck end, and an Azure-Kinect-like one
from above. All views share one padded image size (the largest sensor); pixels outside
a camera's own sensor are never valid (`CameraRig.sensor_mask`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax import _struct as struct
from s2g_jax.geometry.camera import Camera, look_at, make_camera, stack_cameras


@dataclasses.dataclass(frozen=True)
class CameraSpec:
    """One camera of the cell (static). Intrinsics from reference/vs087.md."""

    name: str
    focal: float  # fx = fy (pixels)
    width: int
    height: int
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)


#: The default cell: world frame at the centre of the platen's top, neck toward +x.
CELL_CAMERAS: tuple[CameraSpec, ...] = (
    CameraSpec("d455_left", 390.0, 640, 480, (-0.05, 0.80, 0.50), (-0.02, 0.0, -0.10)),
    CameraSpec("d455_right", 390.0, 640, 480, (-0.05, -0.80, 0.50), (-0.02, 0.0, -0.10)),
    CameraSpec("d435i_neck", 385.0, 640, 480, (0.80, 0.0, 0.45), (0.0, 0.0, -0.10)),
    CameraSpec("azure_top", 504.0, 640, 576, (-0.02, 0.0, 1.05), (-0.02, 0.0, 0.0), (1, 0, 0)),
)


@struct.dataclass
class CameraRig:
    """K cameras rendered at one padded image size.

    Attributes:
        cams: `Camera` with a leading view axis K.
        sensor_size: (K, 2) int32, each camera's own (width, height) in pixels.
        width, height: static padded image size (pixels).
        names: static camera names.
    """

    cams: Camera
    sensor_size: jax.Array
    width: int = struct.field(pytree_node=False)
    height: int = struct.field(pytree_node=False)
    names: tuple[str, ...] = struct.field(pytree_node=False, default=())

    @property
    def num_views(self) -> int:
        return int(self.cams.K.shape[0])

    def full_windows(self) -> jax.Array:
        """(K, 4) int32 pixel rectangles (u0, v0, u1, v1) of the whole sensors."""
        zero = jnp.zeros_like(self.sensor_size)
        return jnp.concatenate([zero, self.sensor_size], axis=1)

    def sensor_mask(self) -> jax.Array:
        """(K, H, W) bool, pixels that exist on each camera's sensor."""
        v = jnp.arange(self.height)[None, :, None]
        u = jnp.arange(self.width)[None, None, :]
        w = self.sensor_size[:, 0, None, None]
        h = self.sensor_size[:, 1, None, None]
        return (u < w) & (v < h)


def make_rig(specs: tuple[CameraSpec, ...] = CELL_CAMERAS, scale: float = 1.0) -> CameraRig:
    """A `CameraRig` from camera specs; ``scale`` shrinks every image (and focal length)
    by that factor, e.g. 0.5 for the fast training path.

    Raises ValueError for an empty spec list, a non-positive scale, or a bad camera.

    Example:
        >>> rig = make_rig()          # the cell's four cameras at full resolution
        >>> small = make_rig(scale=0.25)
    """
    if not specs:
        raise ValueError("make_rig: need at least one camera")
    if not (0 < scale <= 4):
        raise ValueError(f"make_rig: scale must be in (0, 4], got {scale}")
    cams, sizes = [], []
    for s in specs:
        w, h = max(1, round(s.width * scale)), max(1, round(s.height * scale))
        f = s.focal * w / s.width
        K = np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])
        cams.append(make_camera(K, look_at(s.eye, s.target, s.up), s.eye))
        sizes.append((w, h))
    sizes_np = np.array(sizes, np.int32)
    return CameraRig(
        cams=stack_cameras(cams),
        sensor_size=jnp.asarray(sizes_np),
        width=int(sizes_np[:, 0].max()),
        height=int(sizes_np[:, 1].max()),
        names=tuple(s.name for s in specs),
    )


@struct.dataclass
class SensorModel:
    """Depth sensor imperfections; every field is traced.

    Attributes:
        noise_base: () depth noise std at zero range (m).
        noise_quadratic: () growth of the std with range squared (1/m): std = base +
            quadratic * z^2; defaults give ~2 mm at 0.6 m and ~6 cm (1.6 %) at 4 m.
        hole_rate: () probability that a pixel reports no depth (0).
        pose_rot_std: () std of the calibration's rotation error per axis (rad).
        pose_trans_std: () std of the calibration's translation error per axis (m).
    """

    noise_base: jax.Array | float = 0.0005
    noise_quadratic: jax.Array | float = 0.004
    hole_rate: jax.Array | float = 0.0
    pose_rot_std: jax.Array | float = 0.0
    pose_trans_std: jax.Array | float = 0.0


def ideal_sensor() -> SensorModel:
    """A noise-free sensor with perfect calibration (for checks)."""
    return SensorModel(0.0, 0.0, 0.0, 0.0, 0.0)


def noisy_depth(key: jax.Array, depth: jax.Array, sensor: SensorModel) -> jax.Array:
    """Add range-dependent Gaussian noise and holes to depth maps (..., H, W) (m).

    Pixels with no return (0) stay 0; holes are set to 0, as real sensors report them.
    """
    kn, kh = jax.random.split(key)
    std = jnp.asarray(sensor.noise_base) + jnp.asarray(sensor.noise_quadratic) * depth**2
    noisy = depth + std * jax.random.normal(kn, depth.shape, depth.dtype)
    hole = jax.random.uniform(kh, depth.shape) < jnp.asarray(sensor.hole_rate)
    return jnp.where((depth > 0) & ~hole, jnp.maximum(noisy, 0.0), 0.0)


def _skew(w: jax.Array) -> jax.Array:
    z = jnp.zeros_like(w[0])
    return jnp.array([[z, -w[2], w[1]], [w[2], z, -w[0]], [-w[1], w[0], z]])


def rotation_from_vector(w: jax.Array) -> jax.Array:
    """(3, 3) rotation of the axis-angle vector w (3,) (rad), Rodrigues' formula."""
    th = jnp.sqrt(jnp.sum(w**2) + 1e-30)
    k = _skew(w / th)
    return jnp.eye(3, dtype=w.dtype) + jnp.sin(th) * k + (1 - jnp.cos(th)) * (k @ k)


def perturb_cameras(key: jax.Array, cams: Camera, sensor: SensorModel) -> Camera:
    """The calibration a cell believes in: each camera's pose moved by a small random
    rotation and translation (std from ``sensor``). Cameras carry a leading axis K."""
    k = cams.K.shape[0]
    kr, kt = jax.random.split(key)
    w = jnp.asarray(sensor.pose_rot_std) * jax.random.normal(kr, (k, 3))
    dt = jnp.asarray(sensor.pose_trans_std) * jax.random.normal(kt, (k, 3))
    dR = jax.vmap(rotation_from_vector)(w)
    return cams.replace(R=jnp.einsum("kij,kjl->kil", dR, cams.R), t=cams.t + dt)
