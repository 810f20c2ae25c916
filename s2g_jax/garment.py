"""T-shirt pattern measurements (sizes S..XL) and the flat layout of its seam landmarks.

Measurements follow typical adult crew-neck T-shirts laid flat (see
``shared/reference/tshirt.md``); all lengths in metres. The flat layout frame has the
neck toward +x and the garment centred on the platen; "left" is +y (the robot's left,
standing at the hem end and looking toward the neck).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass(frozen=True)
class TShirtSize:
    """Pattern measurements of one T-shirt, metres and radians (garment laid flat).

    Attributes:
        name: size label, e.g. "M".
        half_chest: flat body width (side seam to side seam).
        body_length: high point of shoulder (HPS) to hem.
        shoulder_width: shoulder point to shoulder point.
        sleeve_length: sleeve length from the shoulder point (short sleeve).
        long_sleeve_length: sleeve length of the long-sleeved variant.
        neck_width: neckline width, seam to seam.
        armhole_depth: shoulder point to underarm point, straight.
        front_neck_drop: how far the front neckline dips below the HPS.
        back_neck_drop: how far the back neckline dips below the HPS.
        shoulder_drop: how far the shoulder point sits below the HPS along x.
        sleeve_angle: angle of the sleeve axis from the y axis, toward the hem.
        sleeve_opening: flat width of the short sleeve's hem opening.
        cuff_opening: flat width of the long sleeve's cuff.
    """

    name: str
    half_chest: float
    body_length: float
    shoulder_width: float
    sleeve_length: float
    long_sleeve_length: float
    neck_width: float
    armhole_depth: float
    front_neck_drop: float = 0.08
    back_neck_drop: float = 0.02
    shoulder_drop: float = 0.04
    sleeve_angle: float = math.radians(30.0)
    sleeve_opening: float = 0.165
    cuff_opening: float = 0.10

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name != "name" and not (math.isfinite(v) and v > 0):
                raise ValueError(f"TShirtSize.{f.name} must be a positive finite number, got {v}")
        if self.neck_width >= self.shoulder_width:
            raise ValueError("neck_width must be smaller than shoulder_width")
        if self.shoulder_width > self.half_chest + 0.1:
            raise ValueError("shoulder_width is implausibly wide for half_chest")
        if self.armhole_depth + self.shoulder_drop >= self.body_length:
            raise ValueError("armhole_depth + shoulder_drop must be shorter than body_length")


# Mid-points of the ranges in tshirt.md.
SIZES: dict[str, TShirtSize] = {
    "S": TShirtSize("S", 0.47, 0.70, 0.43, 0.195, 0.61, 0.175, 0.215),
    "M": TShirtSize("M", 0.515, 0.725, 0.46, 0.205, 0.625, 0.185, 0.225),
    "L": TShirtSize("L", 0.555, 0.745, 0.50, 0.215, 0.635, 0.195, 0.235),
    "XL": TShirtSize("XL", 0.605, 0.765, 0.54, 0.225, 0.645, 0.205, 0.245),
}


def hps_x(platen_length: float, size: TShirtSize, margin: float = 0.005) -> float:
    """Flat-layout x of the high point of shoulder (HPS) in the aligned pose.

    The shoulder seams lie just past the board's +x end (the shoulder point
    ``margin`` beyond it), so that front and back meet over the end of the board
    rather than on its top: a seam on the top would tie the back layer through the
    board.
    """
    return platen_length / 2 + size.shoulder_drop + margin


def sleeve_corners(
    size: TShirtSize, side: int, long_sleeve: bool, x_hps: float
) -> tuple[np.ndarray, np.ndarray]:
    """Flat positions of a sleeve hem's two corners: (top fold corner, underarm corner).

    Args:
        size: pattern measurements.
        side: +1 for the left (+y) sleeve, -1 for the right.
        long_sleeve: use the long sleeve length and cuff width.
        x_hps: flat x of the HPS.
    """
    sp = shoulder_point(size, side, x_hps)
    a = size.sleeve_angle if not long_sleeve else 0.5 * size.sleeve_angle + 0.2
    length = size.long_sleeve_length if long_sleeve else size.sleeve_length
    opening = size.cuff_opening if long_sleeve else size.sleeve_opening
    axis = np.array([-math.sin(a), side * math.cos(a)])
    across = np.array([-math.cos(a), -side * math.sin(a)])  # toward the hem side
    top = sp + length * axis
    return top, top + opening * across


def shoulder_point(size: TShirtSize, side: int, x_hps: float) -> np.ndarray:
    """Flat position of the shoulder point (shoulder seam meets armhole)."""
    return np.array([x_hps - size.shoulder_drop, side * size.shoulder_width / 2])


def underarm_point(size: TShirtSize, side: int, x_hps: float) -> np.ndarray:
    """Flat position of the underarm point (side seam meets armhole and sleeve seam)."""
    return np.array([x_hps - size.shoulder_drop - size.armhole_depth, side * size.half_chest / 2])


# ----------------------------------------------------------------- seam curves (flat)
# Each curve maps a parameter t in [0, 1] (array, any shape) to flat xy (..., 2). The
# skeleton's landmarks and the simulator's mesh boundaries are both sampled from
# these, so the two agree exactly.


def neckline(size: TShirtSize, t: np.ndarray, front: bool, x_hps: float) -> np.ndarray:
    """Neckline from HPS right (t=0) through the centre (t=1/2) to HPS left (t=1).

    Half an ellipse: half-width ``neck_width / 2`` across, depth the front or back
    neck drop along -x.
    """
    t = np.asarray(t, np.float64)
    drop = size.front_neck_drop if front else size.back_neck_drop
    phi = np.pi * t
    return np.stack([x_hps - drop * np.sin(phi), -size.neck_width / 2 * np.cos(phi)], -1)


def armhole(size: TShirtSize, side: int, t: np.ndarray, x_hps: float, bulge: float = 0.02):
    """Armhole seam from the shoulder point (t=0) to the underarm point (t=1).

    A straight line bowed ``bulge`` metres toward the body centre line.
    """
    t = np.asarray(t, np.float64)[..., None]
    sp = shoulder_point(size, side, x_hps)
    ua = underarm_point(size, side, x_hps)
    inward = np.array([0.0, side * bulge])
    return sp + t * (ua - sp) - np.sin(np.pi * t) * inward


def hem_corner(size: TShirtSize, side: int, x_hps: float) -> np.ndarray:
    """Flat position of a hem corner (side seam meets hem)."""
    return np.array([x_hps - size.body_length, side * size.half_chest / 2])


def segment(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Straight seam from a (t=0) to b (t=1)."""
    t = np.asarray(t, np.float64)[..., None]
    return np.asarray(a) + t * (np.asarray(b) - np.asarray(a))
