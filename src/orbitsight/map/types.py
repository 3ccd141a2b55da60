"""The 3-D map's containers, shared by the fusion (map/fusion.py, map/obstacles.py)
and the exports and queries (map/export.py, map/query.py).

All poses are in the world frame (formats.md): ``T_world_obj`` places the class's
template frame (catalog.md), so a map object at any lod is rebuilt from
``class_name``, ``params`` and ``T_world_obj`` alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

_QUARTER_Z = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def _rolls(step_deg: float) -> list[np.ndarray]:
    """Rotations about z by every ``step_deg``, the identity first."""
    out = []
    for a in np.radians(np.arange(0.0, 360.0, step_deg)):
        c, s = np.cos(a), np.sin(a)
        out.append(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]))
    return out


_END_FOR_END = np.diag([1.0, -1.0, -1.0])  # a half turn about x

#: The turns of the template frame that an undecided placement may be off by, by the
#: name in ``ObjectEstimate.extra['undecided']`` (``fit.plate``: a solar panel seen with
#: no keypoint, whose hinge may be on either side, and whose length may lie along either
#: side of its outline where both fit the catalog's sizes; a fuel tank with no keypoint
#: that tells its roll and ends): rotations in the template's own frame, the identity
#: left out.  A quarter turn carries the parameters along one
#: axis to the other (``turn_params``).
UNDECIDED_TURNS: dict[str, tuple[np.ndarray, ...]] = {
    "hinge side": (np.diag([-1.0, -1.0, 1.0]),),  # a half turn about z
    "length axis and hinge side": (_QUARTER_Z, np.diag([-1.0, -1.0, 1.0]), _QUARTER_Z.T),
    # a fuel tank's roll about its axis, every 15 degrees, and its turn end for end
    # (``fit.object``, ``FitConfig.cloud_shell``): its lod-0 capsule is the same under both
    "roll and ends": tuple([*_rolls(15.0)[1:], *(_END_FOR_END @ R for R in _rolls(15.0))]),
}


@dataclass
class MapObject:
    """A recognised target fused over frames: a replacing model in the world."""

    id: int
    """Stable map id (unique across objects and obstacles of one map)."""
    class_name: str
    category_id: int
    score: float
    """Mean detection score over the observations."""
    observations: int
    """Frames in which a detection was associated with this object."""
    params: dict[str, float]
    """Filtered template parameters, inside the catalog ranges."""
    T_world_obj: np.ndarray
    """(4, 4) float64 filtered pose."""
    pose_std: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    """(6,) float64 standard deviation of the pose: rotation vector (rad), then
    translation (m), world axes."""
    param_std: dict[str, float] = field(default_factory=dict)
    """Standard deviation of each parameter, metres."""
    first_frame: int = -1
    last_frame: int = -1
    moving: bool = False
    """True when the object's track shows motion (it is then tracked, not averaged)."""
    lower_bounds: tuple[str, ...] = ()
    """Parameters no observation measured, only bounded from below: a solar panel's
    length or width with a side never seen (``fit.plate``); the object reaches at
    least that far."""
    unmeasured: tuple[str, ...] = ()
    """Parameters no observation measured nor bounded: a dish's boom length F when its
    feed was never seen (``fit.rim``), a handrail's height with neither a base keypoint
    nor its surface.  Their value is the fits' guess (the catalog default or the fit's
    start), and their ``param_std`` the spread of a uniform over the catalog range."""
    undecided: str = ""
    """A turn of the frame no observation decided (a key of ``UNDECIDED_TURNS``: a solar
    panel's 'hinge side' when it was only ever seen with no keypoint): the shape at lod 0
    stands where it was seen, but the parts and keypoints the turn moves may be on the
    other side, so the exports give the object at lod 0 (``map.lod.shown_lod``) and name
    its keypoints undecided."""


@dataclass
class MapObstacle:
    """Something in the workspace that is neither a target nor the background."""

    id: int
    points: np.ndarray
    """(N, 3) float64 world points, downsampled."""
    T_world_box: np.ndarray
    """(4, 4) float64 pose of the oriented bounding box's centre and axes."""
    size: np.ndarray
    """(3,) float64 box side lengths along its axes, metres."""
    hull_vertices: np.ndarray
    """(V, 3) float64 convex hull vertices, world."""
    hull_faces: np.ndarray
    """(F, 3) int64 convex hull triangles (outward)."""
    observations: int = 1
    first_frame: int = -1
    last_frame: int = -1


@dataclass
class SceneMap:
    """The fused world-frame map of the swept area."""

    frames_processed: int = 0
    objects: list[MapObject] = field(default_factory=list)
    obstacles: list[MapObstacle] = field(default_factory=list)
    free_space: object | None = None
    """Optional voxel map (map/voxel.py) that knows free, occupied and unknown space."""
