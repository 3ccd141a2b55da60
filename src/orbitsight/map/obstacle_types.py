"""Stage 5b's configuration (``ObstacleConfig``) and what it yields for one frame: its
obstacle clusters (``ObstacleObservation``) and its residual layer (``ResidualFrame``),
``map.obstacles`` computing them."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from orbitsight.map.background import Plane
from orbitsight.refine import MinCutConfig


@dataclass(frozen=True)
class ObstacleConfig:
    """The residual layer and its clustering."""

    z_range_m: tuple[float, float] = (0.3, 3.5)
    """Workspace: depth range (left camera z, metres) in which obstacles are sought."""
    loose_depth: bool = True
    """With stereo, the residual layer is taken from the depth without the edge band
    (``DepthFrame.loose``, ``StereoConfig.obstacle_layer``): denser on small plates, and
    noisier, so the obstacle map keeps only what several frames saw
    (``ObstacleMapConfig.min_support``)."""
    stride_px: int = 2
    """Pixel stride at which the residual layer is sampled."""
    target_dilate_px: int = 4
    """Target masks are dilated by this much (stereo's mixed pixels at their edges) ..."""
    ring_front_m: float = 0.1
    """... except where a pixel of that ring around a detection placed in this frame (and
    not within the ring of one the fit skipped) lies this much nearer the camera than
    every target pixel with depth within ``target_dilate_px`` of it (0: off).  A mixed
    pixel lies between a target and what is behind it, never in front; what is in front
    is an occluder, or the placed target's own part, which its model explains.  The ring
    ate an occluder's edges along every side where it crossed a target in the image:
    f3796901d's tool, 0.7 m in front of a dish, kept 69 % of its surface in the map and
    lost its 5-pixel-wide shaft whole.  Around a skipped detection the ring stays whole:
    freed there, f3696802d's never-placed tank gave a map obstacle on its far side again
    (docs/map.md, *Obstacles*)."""
    ring_front_sources: tuple[str, ...] = ("sensor",)
    """The depth sources (``DepthFrame.source``) for which ``ring_front_m`` applies.  With
    stereo a pixel nearer than the target beside it is as often stereo's own error (hull
    seen 3-4 cm in front of itself next to a target's edge): on 13 stereo map runs the
    rule added 4 map obstacles on no true obstacle and found one obstacle more and one
    fewer."""
    model_margin_m: float = 0.03
    """Points within this distance of a known target model's surface are explained."""
    plane_distance_m: float = 0.015
    """Background plane inlier distance at zero range, metres ..."""
    plane_distance_z2: float = 0.004
    """... plus this times z^2 (stereo depth noise grows with the square of the range)."""
    plane_min_area_m2: float = 0.8
    """A RANSAC plane is background if its inliers cover this area (voxel count
    times voxel area): larger than any obstacle of the catalog's kinds ..."""
    plane_wide_m: float = 1.0
    """... or if they cover ``plane_wide_area_m2`` and spread this wide along both of the
    plane's principal directions (5th to 95th percentile): wider than any obstacle (a
    blanket is at most 0.8 m a side).  Hull seen between targets: f1394402's, 2.0 x 1.5 m
    wide with 0.63-0.78 m^2 of inliers in every frame, was never background before and
    became five map obstacles."""
    plane_wide_area_m2: float = 0.3
    """See ``plane_wide_m`` and ``plane_long_m``."""
    plane_long_m: float = 1.2
    """... or if they cover ``plane_wide_area_m2`` and spread this long along their
    principal direction: longer than any flat obstacle (a 0.8 m blanket spreads at most
    0.77 m along its diagonal; a 1.2 m cable covers 0.05 m^2).  Hull seen in a strip:
    f1494502's, 1.75 x 0.85 m with 0.12-0.67 m^2 of inliers per frame and 0.63 m^2 over
    all its frames, was never background and left three map obstacles of hull.  The
    length is that of one part of the inliers, joined across gaps up to ``plane_gap_m``:
    map92002d's 0.8 m blanket and a few coplanar points of a panel and a rail (5 % of
    the inliers) spread 1.5 m, and as background the blanket's plane took 99 -> 34 % of
    its surface out of the map; its largest part spreads 0.73 m.  f1494502's strip is
    two parts 9-12 cm apart (a target stands on the hull between them)."""
    plane_gap_m: float = 0.12
    """See ``plane_long_m``."""
    max_planes: int = 3
    """Planes sought per frame."""
    ransac_iterations: int = 200
    """RANSAC iterations per plane."""
    plane_merge_deg: float = 5.0
    """A new plane within this angle ..."""
    plane_merge_m: float = 0.03
    """... and this offset of a known one is the same background plane."""
    plane_behind: bool = True
    """Depth beyond a background plane, where the plane was seen (within
    ``plane_behind_margin_m`` of its inliers over the frames), is background: a hull panel
    is opaque, and stereo's errors on it land behind it too (f1494501's and f1494503's
    hull, map obstacles of points 3-8 cm behind the hull's face)."""
    plane_behind_margin_m: float = 0.06
    """See ``plane_behind``."""
    plane_behind_max_share: float = 0.25
    """... but only beyond a plane that the camera does not see through: where it was
    seen, the depth points beyond it (by more than its band) over the frames so far
    are at most this share of those on it (``Background.opaque``).  A hull panel's own
    stereo error puts 2-5 % beyond it (f1494502, f1594603, map92002); f1594603's plane
    at z 0.2 m, points of things in front of the hull at that height, had 169 % (the
    hull and two pieces of debris seen beyond it, which it had dropped from the map).
    A plane seen through more than this explains nothing on it either
    (``Background.sees_through``): that plane had taken the debris, within its band,
    for lying on it."""
    voxel_m: float = 0.015
    """Voxel size of the downsampled residual cloud."""
    cluster_eps_m: float = 0.045
    """DBSCAN neighbourhood radius."""
    cluster_min_points: int = 6
    """DBSCAN core-point neighbours."""
    min_cluster_voxels: int = 20
    """Smaller clusters are noise, unless they are a piece of one cut off by a target:"""
    min_piece_voxels: int = 5
    """a smaller cluster of at least this many voxels, and not a target's own fringe,
    joins an obstacle cluster of the frame when a target in front of both touches both
    in the image, their median depths differ by at most ``piece_depth_m`` and their
    gap is at most ``piece_gap_m`` (one object cut in two by a thin nearer target)."""
    piece_depth_m: float = 0.2
    """See ``min_piece_voxels``.  Set on the one case that needed it, map92003d's
    moving tool behind a handrail, whose two pieces' median depths differ by 14 cm
    (0.1 joined nothing there); no held-out check (docs/map.md)."""
    piece_gap_m: float = 0.15
    """The largest gap between a piece and the obstacle cluster it joins, in the image
    at the piece's depth: the target between them is a thin one, a
    handrail or a cable with the bands about it, not a large body that happens to
    touch both.  Measured: map92003d's tool pieces 7.6 and 9.8 cm apart; the wrong
    join it stops (map92002d, a panel piece beside a box) 47 cm."""
    low_score: float = 0.9
    """Detections scored below this are partial-overlap candidates."""
    touch_px: int = 6
    """A cluster this close (pixels) to a low-score detection's mask overlaps it."""
    occlusion_margin_m: float = 0.05
    """A known target is hidden where the observed depth is this much in front of it."""
    fringe_behind_m: float = 0.15
    """A target's fringe may lie this far behind the target's depth where they touch
    (the far side of a round target, past what its mask covers)."""
    halo_px: float = 16.0
    """A fringe is smaller than the target's mask, unless 95 % of its pixels lie within
    this distance (pixels) of the mask: the band that stereo's spill and an eroded mask
    leave around a thin part is larger than the part's own mask.  The case: f893903's
    handrail at 1.67 m, skipped, whose band of 600-820 pixels (95 % within 12 px of its
    350-590-pixel refined mask) became a map obstacle (docs/map.md, *A thin rail's
    halo*)."""
    own_cut_parts: bool = True
    """Pixels of a confident detection's mask that its min-cut left out (with
    ``residual_obstacles``' ``detector_masks``) are the target's own unless they lie
    behind it (beyond 95 % of the refined mask's depths plus ``own_behind_m``,
    where a loose mask spills onto what is behind): a thin part that the cut lost
    for want of depth (an antenna's feed and mount with stereo) is no obstacle.
    ``MapBuilder`` passes the detector's mask only for detections the fit did not
    place: a placed model explains its own parts, and what its cut left out in
    front of it is an occluder (map92003d's moving tool, where a placed target's
    loose mask covered it, had been swallowed: 89 -> 63 % of its surface covered)."""
    own_behind_m: float = 0.05
    """See ``own_cut_parts``."""
    own_behind_extent_max_m: float = 0.3
    """... or, for a detection of an ``own_round_classes`` class, as far behind as the
    refined mask's half-width across the line of sight where that is larger, up to this
    (0: off): a round target's surface recedes from its front by up to its radius, so
    the far side of a large tank that the cut dropped lies beyond the front's depths
    plus ``own_behind_m`` (f3696802d: a tank of R 0.24 m seen with no keypoint, its
    dropped rim 17 cm behind, became a map obstacle).  0.3 m is the catalog's largest
    tank radius."""
    own_round_classes: tuple[str, ...] = ("fuel_tank",)
    """See ``own_behind_extent_max_m``: the classes whose body is round (a plate or a
    bar is not, and a spill behind it stays a spill)."""
    own_near_px: int = 12
    """A cut part beyond the whole refined mask's depths is still the target's own when
    it lies within ``own_behind_m`` of 95 % of the depths of the refined mask within
    this many pixels of it (0: off): on a large target receding from the camera the
    far end lies beyond the mask's 95th percentile.  Found on fr93201d (RGB-D): a
    solar panel filling the frame, seen with no keypoint, behind an obstacle that cut
    a strip at its far end off the refined mask; the strip became a map obstacle."""
    fringe_gap_m: float = 0.03
    """... and must touch the target in 3-D too: its nearest point within this of the
    target's points near it, plus the footprint at its depth of the band that keeps it
    off the target in the image (``target_dilate_px`` + ``stride_px``).  On the ten
    ``make eval-map`` runs the true fringes came within 2.2 cm plus that band; a tool
    passing 5-10 cm from a handrail, touching it only in the image, was dropped as
    the handrail's fringe until this test."""
    fringe_model_m: float = 0.1
    """... and, when the frame placed a model from the detection, must lie near that
    model: the median distance of its points from the model's surface at most this (a
    fringe is the target's own surface or stereo's spill off it, which a model that is
    somewhat off still passes close to).  Measured with ``scripts/fringe_drops.py`` over
    every second frame of eight stereo runs (f1194203, f1294301, f1294302, f1394403,
    f1494503, f1694703, fr93203, map92003d): of the 87 clusters dropped as a placed
    target's fringe, the 73 on a true obstacle (half their points or more within 2 cm
    of it: tools and brackets lying against a panel, a box or a tank) lay 0.125-0.79 m
    from the model; of the 14 others, 10 lay 0.007-0.055 m from it and 4 (points of
    neither a target nor an obstacle) 0.11-0.84 m.  A degraded mask that bleeds onto an
    obstacle lying against a target gives the 3-D contact test the obstacle's own depth."""
    fringe_plane_m: float = 0.1
    """... and, for a detection of a ``fringe_plane_classes`` class that the fit did not
    place, must lie near the plane through the detection's own points: the median
    distance of its points from that plane (``fit.plate.fit_plane``, 3 cm inliers) at
    most this, the ``fringe_model_m`` of a plate without a model.  f2695703 (stereo):
    a cable 0.44-0.79 m in front of a solar panel that no frame placed (no keypoint
    seen), touching it in the image and, through the panel's mask where it bled onto
    the cable, in 3-D too, was dropped as the panel's fringe in every frame; the true
    fringes of skipped panels in f1394401 lay 0.7-0.8 cm from the plane
    (``scripts/fringe_drops.py``, thirty-fourth session)."""
    fringe_plane_classes: tuple[str, ...] = ("solar_panel",)
    """Classes whose own points lie on one plane (a plate) for ``fringe_plane_m``."""
    fringe_line_m: float = 0.2
    """... and, for a detection of a ``fringe_line_classes`` class that the fit did not
    place, near the line through the detection's own points (a rail: its bar, the
    standoffs at most 0.10 m below it): the median distance of its points from that line
    at most this, ``fringe_model_m`` plus the catalog's highest standoff.  f1294301
    (stereo): a bracket 0.46-0.57 m off the line of a handrail that the fit did not
    place was dropped as the rail's fringe in most frames; the rail's true fringes lay
    2.2 cm from it (``scripts/fringe_drops.py``, thirty-fourth session)."""
    fringe_line_classes: tuple[str, ...] = ("handrail",)
    """Classes whose own points lie along one line (a bar) for ``fringe_line_m``."""
    fringe_grown_m: float = 0.02
    """... or lie on the model grown in one size: the median distance of its points from
    the placed model with one parameter at its catalog maximum at most this.  A size fitted
    short (a grapple fixture's shaft whose top the refined mask cut off, placed at S 0.15
    against 0.29) leaves the rest of the target beyond the model's end, 0.10-0.14 m from
    it (f1794803, eighteenth held-out set: its fixture became a map obstacle); the grown
    model passes through it.  Over every second frame of f1594601, f1494503, f1794803,
    f1394403, map92003d, f1294301 and f1494502 (``scripts/fringe_drops.py``,
    twenty-sixth session) such fringes lay 0.007-0.009 m from the grown model, the 158
    clusters on true obstacles that the rule before ``fringe_model_m`` dropped 0.053 m or
    more (a grown size can still reach an obstacle in line with a target's end)."""
    hidden_fraction: float = 0.6
    """... at this fraction of its projected surface samples that have depth."""
    hidden_samples: int = 300
    """Surface samples projected per known target for the full-overlap test."""
    mincut: MinCutConfig = field(default_factory=lambda: MinCutConfig(erode_px=2,
                                                                       outside_weight=0.0))
    """Min-cut that extends an indirect sign's contour, seeded by the cluster's pixels; no
    outside-mask prior (PCL's behaviour): the cluster is known to be short of the object."""


@dataclass(frozen=True)
class ObstacleObservation:
    """One obstacle cluster seen in one frame."""

    points_world: np.ndarray
    """(N, 3) float64 world points (residual pixels at the config's stride)."""
    mask: np.ndarray
    """(H, W) bool pixels of the cluster, left image."""
    sign: str
    """'residual', 'partial' (overlaps a low-score detection) or 'hidden' (hides a known target)."""
    hides: tuple[int, ...] = ()
    """Map ids of the known targets it hides (sign 'hidden')."""


@dataclass(frozen=True)
class ResidualFrame:
    """The residual layer of one frame and what was found in it."""

    residual: np.ndarray
    """(H, W) bool residual pixels (at the stride; others False)."""
    background: np.ndarray
    """(H, W) bool pixels explained by background planes."""
    planes: list[Plane]
    """Background planes of this frame (known and new), world; those the camera sees
    through explained nothing (``Background.sees_through``)."""
    obstacles: list[ObstacleObservation]
    hidden: list[int]
    """Map ids of known targets hidden in this frame."""
    plane_points: list[tuple[Plane, np.ndarray]] = field(default_factory=list)
    """Each of ``planes`` with its inliers in this frame, (N, 3) world (``Background``)."""
    plane_seen: list[tuple[int, int]] = field(default_factory=list)
    """Per plane of ``planes``, this frame's depth points on it and beyond it where it
    was seen (``Background.count``, for ``Background.observe``; a new plane: where its
    inliers of this frame lie)."""
