"""Stage 4: one detection's replacing model: size, pose, joint refinement.

``fit_object`` chains the steps of ``fit.size``, ``fit.pose`` and ``fit.joint``
and turns every degenerate input into a ``Skip`` with a stated reason instead of
an exception or an invented pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from orbitsight.camera import project
from orbitsight.catalog import get_template
from orbitsight.errors import OrbitsightError, TemplateError
from orbitsight.eval.pose_error import rotation_error_deg
from orbitsight.fit.bar import BarConfig, along_line, foot_turn, measure_bar, place_bar
from orbitsight.fit.cloud import (
    cloud_hypotheses,
    extent_mask,
    extents_from_cloud,
    hypothesis_cost,
    tilted_starts,
)
from orbitsight.fit.fastsdf import parametric_sdf
from orbitsight.fit.joint import (
    JointConfig,
    JointResult,
    finite_rows,
    refine_joint,
    robust_cost,
    subsample,
    surface_depths,
)
from orbitsight.fit.plate import (
    PlateConfig,
    face_from_colour,
    measure_outline,
    measure_thickness,
    on_border,
    place_plate,
    plane_crossings,
    without_edge_faces,
    without_hinge_reach,
)
from orbitsight.fit.pose import PoseConfig, align_axis, kabsch, ransac_pose, second_extent
from orbitsight.fit.rim import RimConfig, measure_rim, place_rim
from orbitsight.fit.sides import SIDE_PARAMS, lower_bounds
from orbitsight.fit.size import (
    SizeConfig,
    cloud_param_mask,
    size_from_cloud,
    size_from_keypoints,
)
from orbitsight.fit.support import SUPPORT_PARAM, SupportConfig, onto_support, standoff_height
from orbitsight.fit.visibility import backfacing_share, view_shares
from orbitsight.structures import (
    DepthFrame,
    Detection,
    LiftedKeypoints,
    ObjectEstimate,
    RefinedObject,
)

#: Classes the cloud-only fit places by default.  Measured on ``make eval``'s and the
#: map recordings (docs/fitting.md section 7): box, grapple fixture and handrail land
#: within about 2 degrees and 0.5 % of the distance; the fuel tank, seen with 2
#: keypoints or with one that lets the cloud decide (``FitConfig.cloud_fewer_seen``),
#: maps within millimetres on stereo too (twelfth session); the antenna dish, where
#: its cloud shows its face (``FitConfig.cloud_min_depth_share``), within a degree
#: with either depth (fifteenth session); the solar panel's side of the hinge is a
#: guess with either depth, so it is placed from its plane and outline instead
#: (``FitConfig.plate``, ``fit.plate``).
CLOUD_ONLY_CLASSES = ("oru_box", "grapple_fixture", "handrail", "fuel_tank", "antenna_dish")
#: ... and with sensor (RGB-D) depth: the same since the fifteenth session (until then
#: the dish was placed with sensor depth only).
CLOUD_ONLY_SENSOR_CLASSES = CLOUD_ONLY_CLASSES


#: A size within this share of its catalog range from its start was left there by the
#: fit (``_left_at_start``), as no measurement lands that close by chance: over the 164
#: map runs' box heights not named unmeasured after the keypoint-fit rule, 86 lay within
#: 1e-6 of the range from the middle (all cloud-only fits), 4 more within 1e-4, 13 more
#: within 1e-3, of about 4 200.
_START_TOL = 1e-4

#: (band m, share) with which ``_left_at_start`` tells the face of a guessed size that
#: the refined points reach, for a class not in ``FitConfig.reach``.
_SIDE_REACH = (0.03, 0.02)


@dataclass(frozen=True)
class FitConfig:
    """Everything ``fit_object`` uses."""

    size: SizeConfig = field(default_factory=SizeConfig)
    """Face-length size estimation."""
    pose: PoseConfig = field(default_factory=PoseConfig)
    """RANSAC over keypoint triplets and the axis-only case."""
    joint: JointConfig = field(default_factory=JointConfig)
    """Joint pose and size refinement."""
    min_points: int = 20
    """Fewest refined points with depth for a fit."""
    model_collinear_m: float = 1e-3
    """Template keypoints closer than this to one line fix only an axis."""
    surface_keypoints: bool = True
    """Move each lifted keypoint behind the visible surface by as much as the model,
    at the joint fit's start, puts it behind its first surface along its ray
    (``fit.joint.surface_depths``): the lift reads the surface, not the keypoint."""
    surface_max_m: float = 0.03
    """...for offsets up to this (a keypoint inside a thin part); larger ones are
    hidden keypoints (one-sided in the joint fit already) or rays that graze a
    silhouette at a start pose slightly off, where the offset means nothing."""
    roll_candidates: int = 2
    """Axis-only case: rolls (best initial cost first) refined jointly."""
    refit_above: float = 0.02
    """Cloud-measured sizes that move by more than this fraction at the final pose
    trigger a second joint fit; smaller moves are just applied."""
    cloud_first_max_nfev: int | None = None
    """Residual evaluations of the first joint fit of a class with cloud-measured
    sizes (its pose only has to be good enough to measure them again); None:
    ``joint.max_nfev``.  Measured on antenna_dish, 8 scenes: 10 saves 17 % of the fit
    time, same mean parameter error (1.00 vs 0.87 %), but bench seed 0's D 0.1 -> 1.0 %."""
    refit_max_nfev: int | None = None
    """Residual evaluations of that second joint fit (it starts at the first one's
    pose); None: ``joint.max_nfev``."""
    max_median_m: float = 0.015
    """A fit whose median absolute signed distance exceeds this did not converge, metres
    (the median, as a few stray points of a neighbour must not fail a good fit)."""
    cloud_only: bool | tuple[str, ...] = CLOUD_ONLY_CLASSES
    """Fewer than 3 keypoints with depth: fit from the refined cloud (``fit.cloud``)
    with the 1-2 keypoints and the rays of those seen without depth as constraints,
    instead of skipping: True for every class, a tuple for those classes, False for
    none.  The default, ``CLOUD_ONLY_CLASSES``, leaves out the classes it places
    badly (docs/fitting.md section 7): a wrong model is worse for a planner than a
    stated skip."""
    cloud_only_sensor: bool | tuple[str, ...] | None = CLOUD_ONLY_SENSOR_CLASSES
    """``cloud_only`` with sensor (RGB-D) depth (``for_depth``); None: the same."""
    cloud_min_seen: int = 2
    """Fewest keypoints seen (with depth, or as rays) for a cloud-only fit, one less for
    a class with a continuous symmetry (the dish: its rim centre and the cloud fix the
    axis).  With fewer, a rail's length or a box's far side is a guess (map92002's
    handrail, seen with no keypoint, was placed 86 degrees off at mid-range sizes;
    map92003's, seen with one, 22-31 mm off)."""
    cloud_fewer_seen: tuple[tuple[str, tuple[str, ...]], ...] = (
        ("fuel_tank", ("lug_a", "lug_b", "feed_port")),)
    """(class, keypoints) placed with one keypoint fewer than ``cloud_min_seen`` seen
    when every keypoint seen is one of these and the cloud decides between the poses
    they leave open (``cloud_decisive_ratio``): a fuel tank's lug or feed port fixes its
    roll about the axis but leaves the half turn that swaps valve and bottom, which the
    valve in the cloud tells; its valve or bottom alone leaves the roll free (make
    eval's tanks, seen with the valve only: 7 placements, median 85 degrees off)."""
    cloud_min_depth_share: tuple[tuple[str, float], ...] = (("antenna_dish", 0.5),)
    """(class, share): a cloud-only fit of the class needs depth on at least this share
    of its refined mask's pixels.  A dish's mount and feed do not fix its boresight;
    its face does.  With stereo, over every third frame of the dev map runs: the 114
    placements of dishes with depth on 69-94 % of their mask (f393401, f593602,
    ho93102, ho93103, map92003) were all within 1.4 degrees and 4.3 %; of the 58 at
    6-32 % (map92001's dish, lit from behind, with depth almost only on its mount;
    f293301's; one of ho93103's) 11 were 13-178 degrees off and 42 over 10 % in their
    parameters (docs/fitting.md section 7)."""
    cloud_decisive_ratio: float = 1.05
    """...: the best brief fit's score must be lower than that of every brief fit more
    than ``cloud_alternative_deg`` away by this factor.  Measured on the RGB-D map
    recordings' tanks seen with one keypoint (docs/fitting.md section 7): of 138
    placements, 34 were 25-180 degrees off, 30 of them with a ratio under 1.03; of the
    104 right ones about 80 % have a ratio over 1.05."""
    cloud_max_backfacing: tuple[tuple[str, float], ...] = (("antenna_dish", 0.3),)
    """(class, share): a cloud-only fit of the class that puts more than this share of
    the cloud's points (those within 2 cm of its surface) on faces turned away from the
    camera is wrong, and the next best brief fit is refined in its place
    (``fit.visibility.backfacing_share``).  On the dishes of f293302d, fr93202d and fr93203d
    seen with no keypoint, the true pose has 0-1 % of the points on back faces, the
    fits turned 180 degrees 93-98 %.  Brief fits are not tested: one still on its way
    to the right pose can have its face in front of the points.  Only the dish: for
    the test grapple (test_fit_cloud, seed 1, no keypoint) the fit at the right roll
    ends 9.9 degrees and 45 mm off with 94 % of its points on the plate's underside,
    and the test turns it into the pose rolled 180 degrees about the shaft, 6 mm off;
    other classes were not measured through the pipeline (docs/fitting.md section 7)."""
    cloud_max_see_through: tuple[tuple[str, float], ...] = (("antenna_dish", 0.3),)
    """(class, share): a cloud-only fit of the class whose camera-facing surface lies in
    front of the frame's depth on more than this share (the camera sees past it,
    ``fit.visibility.view_shares``) is wrong, and the next best brief fit is
    refined in its place.  Needs the frame's depth (``fit_object(depth=...)``).  On the
    RGB-D dishes of fr93202d, fr93203d and f293302d seen with no keypoint (every sixth
    frame), the true poses score 0.1-11 %; fits within 12 mm 0.3-34 %; fits 19-44 mm off
    11-22 %; fits 96-311 mm off 35-93 % (docs/fitting.md section 7)."""
    cloud_retry_median_ratio: float = 2.0
    """A brief fit refined after the best one was found wrong by those tests must fit the
    cloud about as well: its median |sdf| at most this times the first's, plus 1 mm.
    Measured: the right pose of a dish the best fit had turned 180 degrees fits its
    cloud as well (f293302d: 0.2 against 0.3-0.4 mm); fr93203d frame 18's dish, whose
    rim a box hides, was refused at the right boresight with D at its bound (211 mm
    off), and the next fit, 168 degrees off, fitted at 12 mm against 2.2."""
    cloud_shell: tuple[tuple[str, str], ...] = (("fuel_tank", "roll and ends"),)
    """(class, turn) placed as a shell (``Skip.shell``, ``extra['undecided']`` = turn)
    where the cloud-only fit would be refused for too few keypoints seen, or for a cloud
    that does not decide between two poses: a fuel tank's lod-0 capsule is the same
    under a roll about its axis and a turn end for end, which its valve, lugs and feed
    port (a few points, or none in view) would tell.  With sensor depth only
    (``cloud_shell_stereo``)."""
    cloud_shell_stereo: tuple[tuple[str, str], ...] = ()
    """``cloud_shell`` with stereo depth (``for_depth``): its tank clouds with no keypoint
    were 72-619 mm off in a probe of six recordings (docs/fitting.md §7)."""
    cloud_max_hidden: float = 0.4
    """A cloud-only fit with no keypoint seen (``cloud_no_keypoint``) may have at most this
    share of its camera-facing surface, where there is depth, hidden behind something
    nearer (its own parts included: 8-15 % for a dish seen whole): with nothing to
    anchor it, a dish mostly hidden shows neither its rim nor its size, and a fit to
    the sliver seen passes the other tests for want of evidence (f693701d, between a
    panel and a tank: 163 degrees and 315 mm off, 43 % hidden).  Every fourth frame of
    the RGB-D and stereo runs with such dishes (docs/fitting.md section 7): fits within
    42 mm 8-32 % hidden, but two at 52 and 57 % (4 and 44 mm off); every fit over 100 mm
    off 43-77 %."""
    cloud_max_fits: int = 3
    """Brief fits refined fully at most, when those before were found wrong."""
    cloud_no_keypoint: tuple[str, ...] = ("antenna_dish",)
    """Classes given a cloud-only fit with no keypoint seen at all, when the frame's depth
    is given so that ``cloud_max_see_through`` can test the fit: a dish whose rim centre
    hides behind its own boom and whose feed is out of view shows its face, which
    fixes the boresight, and its rim, which fixes D, unless something cuts it."""
    cloud_alternative_deg: float = 60.0
    """A brief fit this far (degrees) from the best is an alternative pose."""
    cloud_score_points: int = 1000
    """Points on which the cloud-only fit scores its starts and picks among the brief
    fits (a fit itself uses ``joint.max_points``)."""
    cloud_starts: int = 4
    """Cloud-only fit: best-scored PCA hypotheses refined briefly."""
    cloud_tilt_deg: float = 10.0
    """A class with a continuous symmetry (the dish) also starts from the best start's
    axis tilted by this much four ways (``fit.cloud.tilted_starts``); 0: off."""
    cloud_start_max_nfev: int = 10
    """Residual evaluations per scale of each brief refinement."""
    cloud_coarse_scales_m: tuple[float, ...] = (0.03,)
    """Wider soft-L1 scales of the brief refinements (rough PCA starts), metres."""
    rays: bool = True
    """Keypoints seen in 2-D (p >= ``ray_min_presence``) but without depth join the
    joint fit as rays: their distance across the ray counts, their depth does not."""
    ray_min_presence: float = 0.5
    """Fewest p for a keypoint without depth to count as a ray."""
    plate: PlateConfig = field(default_factory=PlateConfig)
    """Classes placed from their plane and outline (``fit.plate``) when fewer than 3
    keypoints have depth and the frame's depth and camera are given: the solar panel,
    which a cloud-only fit shrinks to the part seen."""
    bar: BarConfig = field(default_factory=BarConfig)
    """Classes placed from their bar and its ends (``fit.bar``) when fewer keypoints are
    seen than a cloud-only fit needs and the frame's depth and camera are given: the
    handrail, whose position along its bar one keypoint does not fix."""
    rim: RimConfig = field(default_factory=RimConfig)
    """Classes placed from their rim's ellipse (``fit.rim``) when a cloud-only fit finds
    too little depth on them (``cloud_min_depth_share``) and the frame's depth and
    camera are given: the antenna dish, whose face stereo barely sees."""
    part_evidence: tuple[tuple[str, str, str, float, int, float], ...] = (
        ("antenna_dish", "F", "feed_tip", 0.06, 10, 0.025),
        ("grapple_fixture", "S", "knob", 0.06, 10, 0.03))
    """(class, parameter, keypoint, radius m, fewest points, off-axis m): a keypoint or
    cloud fit measures the parameter only where the keypoint was fitted or that many
    refined points lie within the radius of where the fit puts it and farther than the
    off-axis distance from the template's z axis; else ``extra['unmeasured']`` names it
    (the map leaves it out where others measured it).  A dish seen from behind hides its
    feed, and its F stays at the fit's start (f1194201d: 0.425 against 0.257 in all 35
    frames, nineteenth session).  The off-axis distance lies between the boom's radius
    (1.5 cm) and the feed's (4 cm): a boom fitted short has its own points about the
    fitted tip, which are no sign of the feed (f1294302d frames 9 and 15: F 0.43 and
    0.41 against 0.557, 31 and 40 points within 6 cm of the tip, none off the axis;
    twentieth session, docs/fitting.md section 11).  A grapple fixture's shaft length S
    likewise needs its knob (the knob's 3.5 cm radius against the shaft's 2.5 cm): with
    the knob hidden, S was off by more than 10 % in 39 % of stereo fits and 17 % of
    RGB-D ones, against 11 % and 2 % with it seen (``scripts/param_by_keypoint.py``
    over 74 map runs, twenty-sixth session; docs/map.md)."""
    open_ends: tuple[tuple[str, float, float], ...] = (("fuel_tank", 0.02, 0.02),)
    """(class, band m, share): an end of the class's z axis is *open*
    (``extra['open_sides']`` '+z' or '-z', ``fit.sides``) when no keypoint used lies
    past its middle plane (template z = 0) on that side and fewer than ``share`` of
    the refined points lie beyond ``band`` there.  A fuel tank seen from one end shows
    that end's dome, and a cylinder of its radius behind the dome hides behind it: the
    fit leaves C at whatever fits the dome (f2395402's tank 3 with stereo: C 0.00-0.04
    against 0.53 in all 42 frames, placed 22-25 cm short), so C is a lower bound there;
    not where two keypoints with depth measure C by their distance (the bottom and a
    lug).
    Over the 104 kept map runs (offline, on the refined points ``orbitsight run`` keeps)
    the rule without the pair exemption flagged 147 of 1370 tank estimates, C off by 75
    mm at the median against 6 mm for the others, and 64 of the 83 more than 10 cm off
    (docs/fitting.md section 7, *A fuel tank seen from one end*)."""
    reach: tuple[tuple[str, float, float, float], ...] = (("solar_panel", 0.03, 0.02, 0.1),)
    """(class, band m, share, near): a size of the class (``fit.sides.SIDE_PARAMS``) that
    no keypoint distance measured and that the joint fit left within ``near`` of its
    range from its start is measured by the cloud only where at least ``share`` of the
    refined points lie within ``band`` of each of the two edges it spans; else
    ``extra['unmeasured']`` names it and ``extra['guessed_sides']`` the edge not reached
    (``_left_at_start``).  A solar panel cut by the image border with only its hinge-side
    keypoints seen has its length pulled a little off the catalog's middle by the points
    near the border (f3296403d: L 1.095 and 1.099 m against 0.808, 143 mm off).  On
    every 4th frame of the 102 map runs with a box or a panel (thirty-fifth session,
    docs/fitting.md section 12), of the panel sizes that the start rule had not named
    and whose edges the points do not both reach, the 10 lengths within a tenth of the
    range from the start were 16 % off at the median (9 over 10 %) and the 14 farther
    1.7 % (1 over 10 %), which the cloud did measure; widths were about 5 % off either
    way.  For boxes the edge test alone named sizes 2-4 % off against 1-2 % for the
    rest, too close to tell apart: boxes have the start rule alone."""
    part_border_px: int = 10
    """... and a fit that puts the keypoint within this of the image border, or outside
    the image, measured only the part in view (over the 82 map runs, dish fits with F
    measured and the feed tip inside: 1078, F 0.5 % off at the median; at or over the
    border: 160, 17.9 %, 58 over 20 %: a boom cut by the border fitted short)."""
    rim_after_refused: bool = True
    """A rim class whose cloud-only fits were all found wrong (``cloud_max_backfacing``,
    ``cloud_max_see_through``, ``cloud_max_hidden``) is placed from its rim instead."""
    bar_min_depth: int = 0
    """A class of ``bar.classes`` with fewer keypoints with depth than this goes to the
    bar fit even where rays make up the 2 keypoints a cloud-only fit needs."""
    bar_min_depth_stereo: int = 2
    """``bar_min_depth`` with stereo depth (``for_depth``).  Measured on every 4th frame
    of the 40 map runs with a handrail (docs/fitting.md section 10): stereo cloud-only
    fits of rails with 1 keypoint with depth and a ray were 10.6 degrees and 22 mm off
    at the median, 12 of 39 more than 5 cm; with RGB-D, 2.4 degrees and 8 mm."""
    support: SupportConfig | None = field(default_factory=SupportConfig)
    """A mounted class's height above the surface seen around it (``fit.support``),
    when ``fit_object`` is given the points there; None: off."""
    turn_past_margin: float | None = 0.1
    """A mounted class whose height nothing measured (no surface, no foot: ``extra
    ['unmeasured']`` names it) has its turn about the bar from the fit alone; it is
    turned half a turn about the bar when the camera sees past the fitted model on this
    much more of its camera-facing surface than past the turned one (``view_shares``,
    with the frame's depth; None: off).  The standoffs of a rail fitted upside down
    stand where the camera sees the hull (or the rail itself) behind them; pixels
    without depth, the sky's, are no evidence either way.  Over the map runs'
    handrail estimates with S unmeasured, 78 of 380 were turned more than 30 degrees
    (against 16 of 2 795 with S measured); on 61 of them (docs/fitting.md section 8,
    *Upside down*) the margin took the half turn for 6 of the 10 fitted more than 90
    degrees off (f1494503's rail 150-160 -> 29-39 degrees), for one as wrong either way
    (102 -> 122) and for none of the 51 others."""

    support_stereo_ring: bool = False
    """``SupportConfig.standoff_ring`` with stereo depth.  Off: stereo's depth spills past
    a rail's silhouette into the ring, and over the 31 stereo rail estimates of the map
    runs that the ring changes (every frame of the 50 stereo map runs with a handrail,
    fortieth session) S went from 5.6 % off at the median to 7.1-21.4 % (the ring's
    0.5 to 0.95 quantile), map60's rail 6 % short to 34 % long at 0.95."""

    support_stereo_z2: float = 0.004
    """``SupportConfig.inlier_z2`` with stereo depth: the residual layer's stereo
    plane noise (docs/map.md).  With 8 mm alone, stereo's scatter on the hull put
    under half of the points near the plane on it, and the surface was refused."""

    keypoint_weights: tuple[tuple[str, float], ...] = ()
    """(class, weight) pairs: ``JointConfig.keypoint_weight`` for those classes (the
    others keep ``joint.keypoint_weight``); ``for_depth`` sets them per depth source."""
    keypoint_weights_sensor: tuple[tuple[str, float], ...] = ()
    """``keypoint_weights`` with sensor (RGB-D) depth; empty (every class at
    ``joint.keypoint_weight``) by default.  A sensor's cloud fixes a surface to a
    millimetre, and lifted keypoints (2-px noise, the depth of the surface around them)
    can pull a fit off it.  Weight 0.2 for boxes, panels, grapple fixtures and dishes
    was measured (docs/fitting.md section 5): better single frames on every dev
    recording, but on the held-out sets a box whose cloud took in points of the
    surface behind it grew its H by 15 cm in every frame (f293303d, 4.5 -> 49.8 mm),
    where its 8 keypoints had held it; so it is not the default."""
    plate_thickness_sensor: bool = True
    """``PlateConfig.thickness`` with sensor depth: a plate's thickness is measured from
    its edge faces after the outline or keypoint fit (``fit.plate.measure_thickness``),
    not left at the catalog's middle or the keypoint fit's pull (a solar panel's T, 2-5
    cm, was 3.5 cm in every outline fit: f2895901d's panel, 2.3 cm thick, was 18 % off
    in its parameters for it alone)."""

    def for_depth(self, source: str) -> FitConfig:
        """The configuration for depth from ``source`` ('stereo' or 'sensor')."""
        cfg = self
        if source == "sensor" and self.cloud_only_sensor is not None:
            cfg = replace(cfg, cloud_only=self.cloud_only_sensor)
        if source == "sensor":
            cfg = replace(cfg, keypoint_weights=self.keypoint_weights_sensor,
                          plate=replace(cfg.plate, thickness=self.plate_thickness_sensor))
        if source == "stereo":
            cfg = replace(cfg, bar_min_depth=self.bar_min_depth_stereo,
                          cloud_shell=self.cloud_shell_stereo)
        if source == "stereo" and cfg.support is not None:
            cfg = replace(cfg, support=replace(cfg.support, inlier_z2=self.support_stereo_z2,
                                                standoff_ring=self.support_stereo_ring))
        return cfg


@dataclass(frozen=True)
class Skip:
    """A detection that gets no replacing model, and why."""

    reason: str
    """Human-readable reason, e.g. 'too few keypoints with depth (2 < 3)'."""
    detection_index: int | None = None
    """Index of the detection in the frame's detections, if the caller gave one."""
    shell: ObjectEstimate | None = None
    """Where the fit placed the target's shape but not its frame: the placement with the
    turn it could not decide (``extra['undecided']``, e.g. a solar panel's hinge side
    with no keypoint seen, ``fit.plate``).  No estimate (the target's keypoints and its
    lod-1 parts may be on the other side), but the map fuses it (``map.fusion``)."""


def fit_object(
    det: Detection,
    lifted: LiftedKeypoints,
    refined: RefinedObject,
    T_world_cam: np.ndarray,
    cfg: FitConfig = FitConfig(),
    index: int = 0,
    *,
    support: np.ndarray | None = None,
    open_share: float = 0.0,
    depth: DepthFrame | None = None,
    K: np.ndarray | None = None,
    dist: np.ndarray | None = None,
    image: np.ndarray | None = None,
) -> ObjectEstimate | Skip:
    """Place the template of ``det.class_name``: ObjectEstimate, or Skip with a reason.

    lifted (k, 3) and refined (N, 3) are in the left camera frame; T_world_cam is
    the (4, 4) left camera pose; ``index`` goes to ObjectEstimate.detection.
    ``support``: (M, 3) camera-frame points around the detection's mask
    (``fit.support.ring_points``), where a mounted class looks for its surface;
    ``open_share``: the share of that ring looking into open space
    (``fit.support.ring_open_share``), where it measures its height on itself.
    ``depth``, ``K``, ``dist``: the frame's depth and the left camera, with which a
    cloud-only fit is checked against what the camera sees past it
    (``FitConfig.cloud_max_see_through``); without them that check is not made, and
    a plate class (``FitConfig.plate``) seen with fewer than 3 keypoints with depth is
    skipped.  ``image``: the left image (RGB), whose colour tells a plate's faces apart.
    """
    try:
        tpl = get_template(det.class_name)
    except (TemplateError, KeyError, ValueError):
        return Skip(f"unknown class {det.class_name!r}", index)
    if not np.asarray(det.mask).any():
        return Skip("empty mask", index)
    kp_group = dict(cfg.keypoint_weights).get(tpl.name)
    if kp_group is not None:
        cfg = replace(cfg, joint=replace(cfg.joint, keypoint_weight=kp_group))
    pts = np.asarray(refined.points_cam, np.float64).reshape(-1, 3)
    pts = finite_rows(pts)
    if len(pts) == 0:
        return Skip("no valid depth in mask", index)
    if len(pts) < cfg.min_points:
        return Skip(f"too few points with depth ({len(pts)} < {cfg.min_points})", index)
    obs = np.asarray(lifted.points_cam, np.float64)
    k = len(tpl.keypoint_names)
    if obs.shape != (k, 3):
        return Skip(f"{k} keypoints expected for {tpl.name}, got {obs.shape[0]}", index)
    valid = np.asarray(lifted.valid, bool) & np.all(np.isfinite(obs), axis=1)
    weight = np.where(valid, np.asarray(lifted.weight, np.float64), 0.0)
    valid &= weight > 0
    obs = np.where(valid[:, None], obs, 0.0)
    n = int(valid.sum())
    with_rays = _with_rays(lifted, obs, valid, weight, pts, cfg)
    depth_share = len(pts) / max(int(np.asarray(refined.mask).sum()), len(pts), 1)
    view = None
    if depth is not None:
        if K is None:
            raise OrbitsightError("fit_object: depth= needs the camera matrix K= too")
        view = (np.asarray(depth.depth), np.asarray(K, np.float64),
                np.zeros(5) if dist is None else np.asarray(dist, np.float64))
    if n < 3 and view is not None and tpl.name in cfg.plate.classes:
        return _plate(tpl, det, lifted, refined, pts, view, image, T_world_cam, cfg, index, n)
    if (n < 2 and view is not None and tpl.name in cfg.bar.classes
            and (n + int(with_rays[3].sum()) < cfg.cloud_min_seen or n < cfg.bar_min_depth)):
        return _bar(tpl, det, lifted, refined, pts, obs, valid, with_rays[3], view,
                    T_world_cam, cfg, index, n, support, open_share)
    if n < 2:
        return _cloud_only(tpl, det, pts, obs, valid, weight, T_world_cam, cfg, index, n,
                           with_rays, support, open_share, depth_share, view, lifted, refined)

    params, by_keypoints = size_from_keypoints(tpl.name, obs, valid, weight, cfg=cfg.size)
    model_kp = tpl.keypoints_at(params)
    model_line = second_extent(model_kp[valid]) < cfg.model_collinear_m
    obs_line = second_extent(obs[valid]) < cfg.pose.collinear_m
    order = np.arange(k)
    inliers = valid
    continuous = any(sym.kind == "continuous" for sym in tpl.symmetries)
    if model_line and (n >= 3 or continuous):
        starts = align_axis(model_kp, obs, valid, weight, cfg.pose)
        if continuous:  # the roll about the line is the symmetry: one start is enough
            starts = starts[:1]
    elif n < 3:
        return _cloud_only(tpl, det, pts, obs, valid, weight, T_world_cam, cfg, index, n,
                           with_rays, support, open_share, depth_share, view, lifted, refined)
    elif obs_line:
        return Skip("keypoints collinear", index)
    else:
        hyp = ransac_pose(tpl, model_kp, obs, valid, weight, cfg.pose)
        if hyp is None:
            return Skip("keypoints collinear or no consistent keypoint triplet", index)
        order, inliers = hyp.order, hyp.inliers
        if not (np.array_equal(order, np.arange(k)) and np.array_equal(inliers, valid)):
            # sizes again from the inliers only (not needed when they are the keypoints
            # the sizes came from, in template order), then the pose at those sizes
            obs_in = np.zeros_like(obs)
            obs_in[inliers] = obs[inliers]
            back = np.argsort(order)
            params, by_keypoints = size_from_keypoints(tpl.name, obs_in[back], inliers[back],
                                                       weight[back], cfg=cfg.size)
        model_kp = tpl.keypoints_at(params)[order]
        R, t = kabsch(model_kp[inliers], obs[inliers], weight[inliers] + 1e-9)
        starts = [(R, t)]

    obs_r, valid_r, weight_r, only = with_rays
    best = _refine(tpl, pts, obs_r, valid_r, weight_r, starts, params, order, inliers, cfg,
                   ray_only=only)
    med = best.median_abs_sdf_m
    if not best.success or not np.isfinite(med) or med > cfg.max_median_m:
        return Skip(f"fit did not converge (median |sdf| {med:.3f} m, "
                    f"limit {cfg.max_median_m:.3f} m)", index)
    base = _base_seen(tpl, order, inliers)
    best, extra = _on_support(tpl, best, support, pts, open_share, base, cfg)
    best, extra = _turn_by_view(tpl, best, extra, pts, view, cfg)
    if tpl.name in cfg.plate.classes:  # a plate's T: its edge faces, not the fit's pull
        best, extra = _fitted_thickness(tpl, best, extra, refined, det, pts, view, cfg)
    extra = _left_at_start(tpl, best, params, by_keypoints, pts, cfg, extra)
    used = [tpl.keypoint_names[o] for o, u in zip(order, inliers | (valid_r & only), strict=True)
            if u]
    depth_used = [tpl.keypoint_names[o] for o, u in zip(order, inliers, strict=True) if u]
    return _estimate(tpl, det, best, T_world_cam, index, int(inliers.sum()), bool(model_line),
                     rays_used=int(only.sum()),
                     **_unevidenced(tpl, best, pts, used, cfg, extra, view, depth_used))


def _own_mask(refined, det) -> np.ndarray:
    """The object's (H, W) bool mask for the outline, thickness, bar and rim fits: the
    min-cut's, or the detector's where the cut kept nothing (or did not run)."""
    mask = np.asarray(refined.mask, bool) if refined is not None else np.zeros(0, bool)
    return mask if mask.any() else np.asarray(det.mask, bool)


def _plate(tpl, det, lifted, refined, pts, view, image, T_world_cam, cfg: FitConfig,
           index: int, n: int) -> ObjectEstimate | Skip:
    """Fewer than 3 keypoints with depth on a plate (``fit.plate``): its plane from the
    cloud, its sides from the outline, its frame from the keypoints seen in 2-D and
    the colour of its face."""
    few = f"too few keypoints with depth ({n} < 3)"
    depth, K, dist = view
    mask = _own_mask(refined, det)
    outline = measure_outline(mask, pts, K, dist, depth, cfg.plate)
    if isinstance(outline, str):
        return Skip(f"{few}, and the outline fit: {outline}", index)
    rays = lifted.rays if lifted.rays is not None else np.full((len(lifted.valid), 3), np.nan)
    seen = np.all(np.isfinite(rays), axis=1)
    if lifted.presence is not None:
        seen &= np.asarray(lifted.presence) > 0
    kp = plane_crossings(np.where(seen[:, None], rays, np.nan), outline.origin, outline.normal)
    placed = place_plate(tpl.name, outline, kp, face_from_colour(image, mask, cfg.plate),
                         cfg.plate)
    if isinstance(placed, str):
        return Skip(f"{few}, and the outline fit: {placed}", index)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = placed.R, placed.t
    T, params, measured = _thickness(tpl, T, placed.params, outline.normal, mask, view, cfg)
    unmeasured = placed.unmeasured if measured else (*placed.unmeasured, "T")
    if cfg.plate.edge_faces:  # the outline runs past the face where an edge face shows
        T[:3, 3], params = without_edge_faces(tpl.name, T[:3, :3], T[:3, 3], params,
                                              placed.open_sides, outline.normal)
    if cfg.plate.hinge_reach:  # and past the hinge by what the view makes of it
        T[:3, 3], params = without_hinge_reach(tpl.name, T[:3, :3], T[:3, 3], params,
                                               placed.open_sides, outline.normal)
    best = _measured(tpl, T, params, pts, cfg)
    if best.median_abs_sdf_m > cfg.max_median_m:
        return Skip(f"{few}, and the outline fit {_off_cloud(best, cfg)}", index)
    est = _estimate(tpl, det, best, T_world_cam, index, n, False, outline=True,
                    rays_used=int(seen.sum()), open_sides=list(placed.open_sides),
                    unmeasured=unmeasured, face=placed.face)
    if placed.undecided:
        est.extra["undecided"] = placed.undecided
        nor = ", nor its sizes which side is its length" if "axis" in placed.undecided else ""
        return Skip(f"{few}, and the outline fit: no keypoint seen: its outline does not "
                    f"tell the hinge side{nor} (placed as its shell for the map)", index,
                    shell=est)
    return est


def _thickness(tpl, T: np.ndarray, params: dict[str, float], toward: np.ndarray,
               mask: np.ndarray, view, cfg: FitConfig) -> tuple[np.ndarray, dict, bool]:
    """(T_cam_obj, params, measured): a plate's thickness T measured from its edge faces
    (``fit.plate.measure_thickness``, where ``PlateConfig.thickness`` is on), the face
    seen (normal ``toward`` the camera) kept where it is; as given where not measured."""
    if not cfg.plate.thickness or "T" not in params or view is None:
        return T, params, False
    depth, K, dist = view
    th = measure_thickness(tpl.name, T[:3, :3], T[:3, 3], params, toward, mask, depth, K,
                           dist, cfg.plate)
    if th is None:
        return T, params, False
    T = T.copy()
    T[:3, 3] = T[:3, 3] + 0.5 * (params["T"] - th) * np.asarray(toward, np.float64)
    return T, {**params, "T": th}, True


def _fitted_thickness(tpl, best: JointResult, extra: dict, refined, det, pts: np.ndarray,
                      view, cfg: FitConfig) -> tuple[JointResult, dict]:
    """(``best``, ``extra``) for a plate's keypoint fit: its thickness measured from the
    edge faces (``_thickness``) where they measure it, else the fit's T named in
    ``extra['unmeasured']``.  The keypoints, all on the cell face or the hinge's axis,
    hardly fix T (f2895902d's fits of a 28-mm panel: 21-45 mm; with stereo a median
    16 % off, against 24 % for the catalog's middle, and a third of them over 35 %)."""
    T = best.T_cam_obj
    z = T[:3, 2]
    toward = z if z @ T[:3, 3] < 0 else -z
    mask = _own_mask(refined, det)
    T, params, measured = _thickness(tpl, T, best.params, toward, mask, view, cfg)
    if not measured:
        return best, {**extra, "unmeasured": (*extra.get("unmeasured", ()), "T")}
    m = _measured(tpl, T, params, pts, cfg)
    return replace(best, T_cam_obj=T, params=params, rms_sdf_m=m.rms_sdf_m,
                   median_abs_sdf_m=m.median_abs_sdf_m), extra


def _bar(tpl, det, lifted, refined, pts, obs, valid, rays, view, T_world_cam, cfg: FitConfig,
         index: int, n: int, support, open_share: float) -> ObjectEstimate | Skip:
    """Fewer keypoints seen on a handrail than a cloud-only fit needs (``fit.bar``): its
    bar from the cloud, its ends from the outline, its end or centre from the keypoints
    with depth (``obs``, ``valid``) or seen as rays (``rays``: ``_with_rays``), the turn
    about the bar and its height from the mounting surface."""
    few = f"too few keypoints with depth ({n} < 3)"
    depth, K, dist = view
    mask = _own_mask(refined, det)
    open_space = cfg.support is not None and open_share >= cfg.support.open_share
    bar = measure_bar(tpl.name, mask, pts, K, dist, depth, cfg.bar, own_mask=det.mask,
                      mounted=not open_space)
    if isinstance(bar, str):
        return Skip(f"{few}, and the bar fit: {bar}", index)
    kp_s = np.full(len(valid), np.nan)
    kp_s[valid] = (obs[valid] - bar.point) @ bar.axis
    if rays.any():
        ray = np.asarray(lifted.rays, np.float64)[rays]
        ray = ray / np.linalg.norm(ray, axis=1, keepdims=True)
        kp_s[rays] = along_line(ray, bar.point, bar.axis)[0]
    placed = place_bar(tpl.name, bar, kp_s, cfg.bar)
    if isinstance(placed, str):
        return Skip(f"{few}, and the bar fit: {placed}", index)
    if cfg.support is None or support is None:
        return Skip(f"{few}, and the bar fit: no surface around it was given", index)
    spec = SUPPORT_PARAM[tpl.name]
    params = {**tpl.default_params(), **placed.params}

    def frame(z):
        z = z - (z @ placed.x) * placed.x
        z /= np.linalg.norm(z)
        T = np.eye(4)
        T[:3, :3] = np.column_stack([placed.x, np.cross(z, placed.x), z])
        T[:3, 3] = placed.centre - (params[spec.param] + spec.axis_offset_m) * z
        return T

    # turned, and its height measured, by the surface it is mounted on, else by a foot
    moved = None if open_space else onto_support(tpl.name, frame(bar.toward), params,
                                                 support, cfg.support)
    if moved is not None:
        T, params, extra = moved
    else:
        feet = valid & np.isin(tpl.keypoint_names, spec.base_keypoints)
        turned = foot_turn(tpl.name, obs[feet], bar)
        if turned is None:
            where = "in open space" if open_space else "its mounting surface is not found"
            return Skip(f"{few}, and the bar fit: {where}, and no foot seen with depth "
                        "turns it", index)
        z, params[spec.param] = turned
        T, extra = frame(z), {"foot_height": True}
    best = _measured(tpl, T, params, pts, cfg)
    if best.median_abs_sdf_m > cfg.max_median_m:
        return Skip(f"{few}, and the bar fit {_off_cloud(best, cfg)}", index)
    return _estimate(tpl, det, best, T_world_cam, index, n, False, outline=True,
                     rays_used=int(rays.sum()), open_sides=list(placed.open_sides),
                     unmeasured=placed.unmeasured, **extra)


def _rim(tpl, det, lifted, refined, pts, obs, valid, rays, view, T_world_cam, cfg: FitConfig,
         index: int, n: int, few: str) -> ObjectEstimate | Skip:
    """A dish with too little depth on its face for a cloud-only fit (``fit.rim``): its
    boresight and centre from its rim's ellipse, D from the depth there is, F from its
    feed keypoint (``rays``: the keypoints seen in 2-D only, ``_with_rays``)."""
    depth, K, dist = view
    mask = _own_mask(refined, det)
    rim = measure_rim(mask, pts, K, dist, depth, cfg.rim)
    if isinstance(rim, str):
        return Skip(f"{few}, and the rim fit: {rim}", index)
    ray = np.full((len(valid), 3), np.nan)
    if rays.any():
        ray[rays] = np.asarray(lifted.rays, np.float64)[rays]
        ray[rays] /= np.linalg.norm(ray[rays], axis=1, keepdims=True)
    placed = place_rim(tpl.name, rim, pts, obs, valid, ray, rays, cfg.rim, lod=cfg.joint.lod,
                       view=view)
    if isinstance(placed, str):
        return Skip(f"{few}, and the rim fit: {placed}", index)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = placed.R, placed.t
    best = _measured(tpl, T, placed.params, pts, cfg)
    if best.median_abs_sdf_m > cfg.max_median_m:
        return Skip(f"{few}, and the rim fit {_off_cloud(best, cfg)}", index)
    why = _inconsistent(tpl, best, pts, cfg.joint, None,
                        dict(cfg.cloud_max_see_through).get(tpl.name), view)
    if why is not None:
        return Skip(f"{few}, and the rim fit {why}", index)
    return _estimate(tpl, det, best, T_world_cam, index, n, False, rim=True,
                     rays_used=int(rays.sum()), unmeasured=placed.unmeasured,
                     rim_margin_m=placed.margin, rim_view_margin_m=placed.view_margin,
                     rim_coverage=rim.coverage)


def _unevidenced(tpl, best: JointResult, pts: np.ndarray, used: list[str], cfg: FitConfig,
                 extra: dict, view=None, with_depth: list[str] | None = None) -> dict:
    """``extra`` with ``unmeasured`` naming the parameters of ``FitConfig.part_evidence``
    that nothing measured: their keypoint not among the ``used`` and too few of the
    refined points ``pts`` near where the fit puts it and off the template's z axis, or
    (``view``: depth, K, dist) that place within ``part_border_px`` of the image border
    or outside it; and the ends of ``FitConfig.open_ends`` nothing saw (``_open_ends``,
    ``with_depth``: the keypoints used with depth)."""
    names = list(tpl.keypoint_names)
    extra = _open_ends(tpl, best, pts, used, cfg, extra, with_depth)
    guessed = []
    for cls, param, kp, radius, least, off_axis in cfg.part_evidence:
        if cls != tpl.name or kp in used:
            continue
        T = best.T_cam_obj
        at = T[:3, :3] @ tpl.keypoints_at(best.params)[names.index(kp)] + T[:3, 3]
        off = np.linalg.norm(((pts - T[:3, 3]) @ T[:3, :3])[:, :2], axis=1) > off_axis
        cut = False
        if view is not None:  # the part runs on out of view: what is seen is a lower bound
            # with and without the lens distortion, which folds points far outside back in
            uv = np.concatenate([project(view[1], d, at[None]) for d in (view[2], np.zeros(5))])
            cut = not (np.all(np.isfinite(uv))
                       and not on_border(uv, view[0].shape, cfg.part_border_px).any())
        if cut or int(((np.linalg.norm(pts - at, axis=1) <= radius) & off).sum()) < least:
            guessed.append(param)
    if not guessed:
        return extra
    return {**extra, "unmeasured": tuple(dict.fromkeys((*extra.get("unmeasured", ()),
                                                        *guessed)))}


def _left_at_start(tpl, best: JointResult, start: dict[str, float], by_keypoints: np.ndarray,
                   pts: np.ndarray, cfg: FitConfig, extra: dict) -> dict:
    """``extra`` with ``unmeasured`` naming the parameters that no keypoint distance
    measured (``by_keypoints``, ``size_from_keypoints``) and that the joint fit left at
    their ``start``, the catalog's middle, or (``FitConfig.reach``) near it with their
    two edges not both reached by the refined points ``pts``: nothing measured them.  An
    ORU box seen on its handle face alone keeps its height at the start (its keypoints
    seen all lie on that face, and the face's points fix where the face is, not how deep
    the box is behind it); a solar panel cut by the image border with only its
    hinge-side keypoints seen, its length.  Over the 158 map runs of the thirty-fifth
    session 486 estimates had a box's H, L or W or a panel's L exactly at the middle; at
    the median over their runs the parameter 13-36 % off against 1.5-3.7 % for the same
    runs' other estimates of the class, the centre 20-148 mm against 8-16 mm
    (docs/fitting.md section 12).  Where the points reach one of the faces such a
    parameter spans (``fit.sides.SIDE_PARAMS``) and not the other, ``guessed_sides``
    names the other: the map keeps the face seen in place when it fuses the parameter
    from other frames (``map.fusion``); unlike ``open_sides`` it says nothing of a lower
    bound."""
    names = tpl.param_names
    span = np.array([np.subtract(*tpl.param_ranges[n][::-1]) for n in names])
    off = np.abs([best.params[n] - start[n] for n in names]) / span  # share of the range
    free = {n for n, k in zip(names, by_keypoints, strict=True) if not k}
    if not free:  # the keypoints measured every size (most fits)
        return extra
    left = [n for n, o in zip(names, off, strict=True) if n in free and o <= _START_TOL]
    spec = [(band, share, near) for cls, band, share, near in cfg.reach if cls == tpl.name]
    band, share, near = spec[0] if spec else (*_SIDE_REACH, 0.0)
    T = best.T_cam_obj
    q = (pts - T[:3, 3]) @ T[:3, :3]
    open_axes = {s[1] for s in extra.get("open_sides", ())}
    sides = []
    for axis, name in SIDE_PARAMS.get(tpl.name, {}).items():
        if name not in free or axis in open_axes or not len(q):
            continue
        c, half = q[:, "xyz".index(axis)], 0.5 * best.params[name]
        reached = [np.mean(sign * c > half - band) >= share for sign in (-1.0, 1.0)]
        if spec and off[names.index(name)] <= near and not all(reached) and name not in left:
            left.append(name)
        if name in left and reached[0] != reached[1]:
            sides.append(("+" if reached[0] else "-") + axis)
    if not left:
        return extra
    out = {**extra, "unmeasured": tuple(dict.fromkeys((*extra.get("unmeasured", ()), *left)))}
    if sides:
        out["guessed_sides"] = [*extra.get("guessed_sides", ()), *sides]
    return out


def _open_ends(tpl, best: JointResult, pts: np.ndarray, used: list[str], cfg: FitConfig,
               extra: dict, with_depth: list[str] | None = None) -> dict:
    """``extra`` with the ends of ``FitConfig.open_ends`` that nothing saw added to
    ``open_sides``, and the parameter they bound to ``unmeasured``; none where two
    keypoints ``with_depth`` measure that parameter by their distance along z (a tank's
    bottom and a lug)."""
    spec = [(band, share) for cls, band, share in cfg.open_ends if cls == tpl.name]
    if not spec or len(pts) == 0:
        return extra
    band, share = spec[0]
    if with_depth:
        name = SIDE_PARAMS[tpl.name]["z"]
        mid = tpl.default_params()  # mid-range: a step stays inside the catalog's range
        moved = {**mid, name: mid[name] + 0.01}
        slope = (tpl.keypoints_at(moved)[:, 2] - tpl.keypoints_at(mid)[:, 2]) / 0.01
        if np.ptp(slope[np.isin(tpl.keypoint_names, with_depth)]) > 0.1:
            return extra
    T = best.T_cam_obj
    z = (pts - T[:3, 3]) @ T[:3, 2]
    kz = tpl.keypoints_at(best.params)[:, 2]
    used_z = kz[np.isin(tpl.keypoint_names, used)]
    ends = [s for s, sign in (("+z", 1.0), ("-z", -1.0))
            if not np.any(sign * used_z > band) and np.mean(sign * z > band) < share]
    if not ends or len(ends) == 2:  # both: the cloud lies on the middle plane, no cue
        return extra
    sides = tuple(dict.fromkeys((*extra.get("open_sides", ()), *ends)))
    bound = tuple(sorted(lower_bounds(tpl.name, sides)))
    return {**extra, "open_sides": list(sides),
            "unmeasured": tuple(dict.fromkeys((*extra.get("unmeasured", ()), *bound)))}


def _measured(tpl, T: np.ndarray, params: dict[str, float], pts: np.ndarray,
              cfg: FitConfig) -> JointResult:
    """A placement measured rather than fitted (``_plate``, ``_bar``) as a JointResult,
    with the signed distances of the refined points (the joint fit's subset) to it."""
    x = np.array([params[k] for k in tpl.param_names], np.float64)
    sub = subsample(pts, cfg.joint.max_points, cfg.joint.seed)
    sdf = parametric_sdf(tpl.name, cfg.joint.lod).sdf(x, (sub - T[:3, 3]) @ T[:3, :3])
    return JointResult(T, params, 0.0, float(np.sqrt(np.mean(sdf**2))),
                       float(np.median(np.abs(sdf))), 0, True)


def _off_cloud(best: JointResult, cfg: FitConfig) -> str:
    return (f"does not fit the cloud (median |sdf| {best.median_abs_sdf_m:.3f} m, "
            f"limit {cfg.max_median_m:.3f} m)")


def _with_rays(lifted: LiftedKeypoints, obs, valid, weight, pts, cfg: FitConfig):
    """(obs, valid, weight, ray_only (k,)) with the keypoints seen in 2-D but without
    depth added (``FitConfig.rays``), each at the cloud's median depth on its ray (any
    point of the ray would do); ray_only is all False without such keypoints."""
    only = np.zeros(len(valid), bool)
    if cfg.rays and lifted.rays is not None and lifted.presence is not None:
        ray = np.asarray(lifted.rays, np.float64).reshape(-1, 3)
        p = np.asarray(lifted.presence, np.float64).reshape(-1)
        only = ~valid & np.all(np.isfinite(ray), axis=1) & (p >= cfg.ray_min_presence)
    if not only.any():
        return obs, valid, weight, only
    z = float(np.median(pts[:, 2]))
    return (np.where(only[:, None], ray * z, obs), valid | only, np.where(only, p, weight),
            only)


def _base_seen(tpl, order, used) -> bool:
    """Whether a keypoint on the mounting surface (``SupportSpec.base_keypoints``) is
    among the ``used`` (k,) observed keypoints, observed i being template order[i]."""
    spec = SUPPORT_PARAM.get(tpl.name)
    if spec is None:
        return False
    names = tpl.keypoint_names
    return any(u and names[o] in spec.base_keypoints for o, u in zip(order, used, strict=True))


def _on_support(tpl, best, support, pts, open_share: float, base_seen: bool,
                cfg: FitConfig):
    """``best`` with a mounted class's origin on the surface around it (``fit.support``),
    or in open space, when no keypoint on its base was fitted (``base_seen``), its
    height from its own standoffs in the refined points ``pts``; and the extras that
    say so.  Unchanged when neither applies; then, without a base keypoint, the extra
    ``unmeasured`` names the height parameter (the fusion leaves it out)."""
    spec = SUPPORT_PARAM.get(tpl.name)
    # the height of a mounted class is measured by a base keypoint, the surface or the
    # standoffs; otherwise it is the fit's start, and the map does not average it
    guess = {} if spec is None or base_seen else {"unmeasured": (spec.param,)}
    if cfg.support is None or support is None:
        return best, guess
    if open_share < cfg.support.open_share:
        moved = onto_support(tpl.name, best.T_cam_obj, best.params, support, cfg.support)
    elif not base_seen:
        moved = standoff_height(tpl.name, best.T_cam_obj, best.params, pts, support,
                                open_share, cfg.support)
    else:
        moved = None
    if moved is None:
        return best, guess
    T, params, extra = moved
    return replace(best, T_cam_obj=T, params=params), extra


def _refine(tpl, pts, obs, valid, weight, starts, params, order, inliers, cfg: FitConfig,
            prior_mask=None, ray_only=None):
    """Joint fits from ``starts`` (the best ``roll_candidates`` by initial cost), the
    cloud-measured sizes again at the best one's pose: the best JointResult.
    ``prior_mask`` (P,) adds parameters tied to their start (cloud-only extents);
    ``ray_only`` (k,) marks the keypoints that are rays (``_with_rays``)."""
    only = ray_only if ray_only is not None and ray_only.any() else None
    results = []
    from_cloud = cloud_param_mask(tpl.name)
    if prior_mask is not None:
        from_cloud = from_cloud | prior_mask
    # the joint fit's point subset, drawn once (refine_joint and robust_cost draw the
    # same subset from it again: a no-op); size_from_cloud keeps every point
    sub = subsample(pts, cfg.joint.max_points, cfg.joint.seed)
    scored = starts if len(starts) == 1 else sorted(
        starts, key=lambda s: robust_cost(tpl.name, s[0], s[1], params, sub, cfg.joint))
    first = cfg.joint
    if from_cloud.any() and cfg.cloud_first_max_nfev is not None:
        first = replace(cfg.joint, max_nfev=cfg.cloud_first_max_nfev)
    def at_surface(R, t, p):  # the keypoints moved behind the surface they were lifted on
        if not cfg.surface_keypoints:
            return obs
        lifted = valid if only is None else valid & ~only
        off = surface_depths(tpl.name, R, t, p, order, lifted, lod=cfg.joint.lod)
        off[off > cfg.surface_max_m] = 0.0  # a hidden keypoint, or a ray grazing a silhouette
        norm = np.linalg.norm(obs, axis=1, keepdims=True)
        return obs + off[:, None] * np.divide(obs, norm, out=np.zeros_like(obs), where=norm > 0)

    for R, t in scored[: max(cfg.roll_candidates, 1)]:
        p_start = size_from_cloud(tpl.name, params, (pts - t) @ R)
        results.append(refine_joint(tpl.name, R, t, p_start, sub, at_surface(R, t, p_start),
                                    valid, weight, order=order, kp_inlier=inliers,
                                    prior=p_start, prior_mask=from_cloud, cfg=first,
                                    kp_ray_only=only))
    best = min(results, key=lambda r: r.cost)
    R, t = best.T_cam_obj[:3, :3], best.T_cam_obj[:3, 3]
    p_cloud = size_from_cloud(tpl.name, best.params, (pts - t) @ R)
    if p_cloud != best.params:  # cloud-measured sizes again, at the final pose
        changed = max(abs(p_cloud[n] - best.params[n]) / max(abs(best.params[n]), 1e-3)
                      for n in p_cloud)
        if changed > cfg.refit_above:
            jcfg = cfg.joint if cfg.refit_max_nfev is None else replace(
                cfg.joint, max_nfev=cfg.refit_max_nfev)
            best = refine_joint(tpl.name, R, t, p_cloud, sub, at_surface(R, t, p_cloud), valid,
                                weight, order=order, kp_inlier=inliers, prior=p_cloud,
                                prior_mask=from_cloud, cfg=jcfg, kp_ray_only=only)
        else:
            best = replace(best, params=p_cloud)
    return best


def _turn_by_view(tpl, best: JointResult, extra: dict, pts: np.ndarray, view,
                  cfg: FitConfig) -> tuple[JointResult, dict]:
    """``best`` turned half a turn about its bar when its height is unmeasured and the
    camera sees past it more than past the turned pose (``FitConfig.turn_past_margin``);
    unchanged otherwise, or when the turned pose does not fit the cloud."""
    spec = SUPPORT_PARAM.get(tpl.name)
    if (view is None or spec is None or cfg.turn_past_margin is None
            or spec.param not in extra.get("unmeasured", ())):
        return best, extra
    # pi about the bar's axis: object x through (0, 0, S + the axis offset)
    h = best.params[spec.param] + spec.axis_offset_m
    M = np.diag([1.0, -1.0, -1.0, 1.0])
    M[2, 3] = 2.0 * h
    turned = best.T_cam_obj @ M
    now = view_shares(tpl.name, best.params, best.T_cam_obj, *view, lod=cfg.joint.lod)
    other = view_shares(tpl.name, best.params, turned, *view, lod=cfg.joint.lod)
    if not (now.past - other.past > cfg.turn_past_margin):  # NaN: no depth to tell
        return best, extra
    flipped = _measured(tpl, turned, best.params, pts, cfg)
    if flipped.median_abs_sdf_m > cfg.max_median_m:
        return best, extra
    return flipped, {**extra, "turned_by_view": round(now.past - other.past, 3)}


def _estimate(tpl, det, best, T_world_cam, index, used, axis_only, **extra) -> ObjectEstimate:
    med = best.median_abs_sdf_m
    T_cam_obj = best.T_cam_obj
    T_world_obj = np.asarray(T_world_cam, np.float64) @ T_cam_obj
    return ObjectEstimate(
        class_name=tpl.name, category_id=int(tpl.category_id), score=float(det.score),
        params=best.params, T_cam_obj=T_cam_obj, T_world_obj=T_world_obj, detection=index,
        residual_m=best.rms_sdf_m,
        extra={"keypoints_used": used, "nfev": best.nfev,
               "median_abs_sdf_m": med,
               "axis_only": axis_only, **extra},
    )


def _alternative_ratio(tpl, R: np.ndarray, brief, costs: np.ndarray, min_deg: float) -> float:
    """The lowest score among the ``brief`` fits more than ``min_deg`` from rotation
    ``R`` (the best's; up to the class's symmetries), over the lowest of all; inf when
    none is that far."""
    far = [c for r, c in zip(brief, costs, strict=True)
           if rotation_error_deg(r.T_cam_obj[:3, :3], R, tpl.symmetries) > min_deg]
    return float(min(far) / max(costs.min(), 1e-12)) if far else float("inf")


def _near_pose(tpl, A: np.ndarray, B: np.ndarray, deg: float = 5.0, m: float = 0.02) -> bool:
    """Poses A and B (4, 4) within ``deg`` (under the class's symmetries) and ``m``."""
    return (float(np.linalg.norm(A[:3, 3] - B[:3, 3])) <= m
            and rotation_error_deg(A[:3, :3], B[:3, :3], tpl.symmetries) <= deg)


def _inconsistent(tpl, fit: JointResult, pts: np.ndarray, joint: JointConfig,
                  max_back: float | None, max_see: float | None, view,
                  max_hidden: float | None = None) -> str | None:
    """Why the fit cannot be what the camera sees, or None: it explains more than
    ``max_back`` of ``pts`` with faces turned away from the camera, the camera sees past
    more than ``max_see`` of its camera-facing surface (``view``: depth, K, dist), or
    more than ``max_hidden`` of that surface is hidden behind something nearer."""
    T, params = fit.T_cam_obj, fit.params
    if max_back is not None:
        back = backfacing_share(tpl.name, T[:3, :3], T[:3, 3], params, pts, joint)
        if np.isfinite(back) and back > max_back:
            return (f"shows the camera its back faces ({100 * back:.0f} % of the points, "
                    f"limit {100 * max_back:.0f} %)")
    if max_see is not None and view is not None:
        shares = view_shares(tpl.name, params, T, *view, lod=joint.lod)
        if np.isfinite(shares.past) and shares.past > max_see:
            return (f"lies where the camera sees past it ({100 * shares.past:.0f} % of its "
                    f"visible surface, limit {100 * max_see:.0f} %)")
        if max_hidden is not None and not shares.hidden <= max_hidden:
            return (f"is hidden behind something nearer on {100 * shares.hidden:.0f} % of its "
                    f"visible surface (with no keypoint seen the limit is "
                    f"{100 * max_hidden:.0f} %)")
    return None


def _cloud_only(tpl, det, pts, obs, valid, weight, T_world_cam, cfg: FitConfig, index: int,
                n: int, with_rays, support=None, open_share: float = 0.0,
                depth_share: float = 1.0, view=None, lifted=None,
                refined=None) -> ObjectEstimate | Skip:
    """Fewer than 3 keypoints with depth: PCA hypotheses from the cloud (``fit.cloud``),
    each refined briefly (the 0-2 keypoints as constraints), the best refined fully,
    then stood on its mounting surface as a keypoint fit is (``_on_support``).
    ``depth_share``: the share of the refined mask's pixels the cloud holds; ``view``:
    (depth (H, W), K, dist) of the frame, or None; ``lifted``, ``refined``: for a rim
    class (``FitConfig.rim``) with too little depth, placed from its rim instead."""
    few = f"too few keypoints with depth ({n} < 3)"
    if not (cfg.cloud_only is True or (cfg.cloud_only and tpl.name in cfg.cloud_only)):
        return Skip(few, index)
    obs_r, valid_r, weight_r, only = with_rays
    seen = n + int(only.sum())
    need = cfg.cloud_min_seen - any(sym.kind == "continuous" for sym in tpl.symmetries)
    max_see = dict(cfg.cloud_max_see_through).get(tpl.name)
    if view is not None and max_see is not None and tpl.name in cfg.cloud_no_keypoint:
        need = 0
    fewer = dict(cfg.cloud_fewer_seen).get(tpl.name, ())
    names = np.asarray(tpl.keypoint_names)[valid_r]
    decide = seen < need and len(names) > 0 and all(k in fewer for k in names)
    if decide:
        need -= 1
    shell_turn = dict(cfg.cloud_shell).get(tpl.name)
    shell = ""  # the skip's reason, where the fit goes on to place a shell
    if seen < need:
        shell = f"{few}, {seen} seen in all (the cloud-only fit needs {need})"
        if shell_turn is None:
            return Skip(shell, index)
        decide = False
    min_share = dict(cfg.cloud_min_depth_share).get(tpl.name, 0.0)
    if depth_share < min_share and view is not None and tpl.name in cfg.rim.classes:
        return _rim(tpl, det, lifted, refined, pts, obs, valid, only, view, T_world_cam, cfg,
                    index, n, f"{few}, depth on {100 * depth_share:.0f} % of the mask")
    if depth_share < min_share:
        return Skip(f"{few}, and depth on {100 * depth_share:.0f} % of the mask (the "
                    f"cloud-only fit of {tpl.name} needs {100 * min_share:.0f} %)", index)
    params, by_keypoints = tpl.default_params(), np.zeros(len(tpl.param_names), bool)
    if n >= 2:
        params, by_keypoints = size_from_keypoints(tpl.name, obs, valid, weight, cfg=cfg.size)
    sub = subsample(pts, cfg.joint.max_points, cfg.joint.seed)
    # the starts are scored, and the brief fits chosen, on more points than a fit uses:
    # with 0-1 keypoints the hypotheses are close, and 200 points decide by chance
    score = replace(cfg.joint, max_points=cfg.cloud_score_points)
    scored = subsample(pts, score.max_points, score.seed)  # drawn once for every score
    starts = cloud_hypotheses(tpl.name, params, pts, obs_r, valid_r, score,
                              keep=max(cfg.cloud_starts, 1), kp_ray_only=only,
                              score_points=scored)
    if cfg.cloud_tilt_deg > 0 and any(s.kind == "continuous" for s in tpl.symmetries):
        starts += tilted_starts(tpl.name, params, starts[0][0], pts.mean(axis=0),
                                cfg.cloud_tilt_deg)
    quick = replace(cfg.joint, max_nfev=cfg.cloud_start_max_nfev,
                    coarse_sdf_scales_m=cfg.cloud_coarse_scales_m)
    from_cloud = cloud_param_mask(tpl.name)
    brief = []
    for R, t in starts:
        p0 = size_from_cloud(tpl.name, params, (pts - t) @ R)
        brief.append(refine_joint(tpl.name, R, t, p0, sub, obs_r, valid_r, weight_r,
                                  kp_inlier=valid_r, prior=p0, prior_mask=from_cloud, cfg=quick,
                                  kp_ray_only=only))
    costs = np.array([hypothesis_cost(
        tpl.name, r.T_cam_obj[:3, :3], r.T_cam_obj[:3, 3], r.params, scored, obs_r, valid_r,
        score, kp_ray_only=only) for r in brief])
    order = np.argsort(costs, kind="stable")
    if decide:
        R = brief[order[0]].T_cam_obj[:3, :3]
        ratio = _alternative_ratio(tpl, R, brief, costs, cfg.cloud_alternative_deg)
        if ratio < cfg.cloud_decisive_ratio:
            shell = (f"{few}, {seen} seen: the cloud does not decide between two poses "
                     f"(score ratio under {cfg.cloud_decisive_ratio})")
            if shell_turn is None:
                return Skip(shell, index)
        order = order[:1]  # decided for the best brief fit: no other is tried
    # the best brief fit, refined fully; when the fit explains the cloud with faces
    # turned away from the camera, or lies where the camera sees past it, it is wrong,
    # and the next best is refined instead
    max_back = dict(cfg.cloud_max_backfacing).get(tpl.name)
    wrong: list[str] = []
    first_med = 0.0
    refused: list[np.ndarray] = []  # brief poses whose fits were found wrong, and those fits
    for k in [*order, None]:
        if k is None or len(wrong) >= cfg.cloud_max_fits:
            more = f" (and {len(wrong) - 1} other fits)" if len(wrong) > 1 else ""
            refused = f"{few}: the cloud-only fit {wrong[0]}{more}"
            if cfg.rim_after_refused and view is not None and tpl.name in cfg.rim.classes:
                return _rim(tpl, det, lifted, refined, pts, obs, valid, only, view,
                            T_world_cam, cfg, index, n, refused)
            return Skip(refused, index)
        b = brief[k]
        R = b.T_cam_obj[:3, :3]
        if any(_near_pose(tpl, b.T_cam_obj, T) for T in refused):
            continue  # the same start again: its fit would be refused too
        p_ext, t = extents_from_cloud(tpl.name, b.params, R, b.T_cam_obj[:3, 3], pts)
        best = _refine(tpl, pts, obs_r, valid_r, weight_r, [(R, t)], p_ext, np.arange(len(obs)),
                       valid_r, cfg, prior_mask=extent_mask(tpl.name), ray_only=only)
        med = best.median_abs_sdf_m
        if not best.success or not np.isfinite(med) or med > cfg.max_median_m:
            if not wrong:
                return Skip(f"{few} and the cloud-only fit did not converge (median |sdf| "
                            f"{med:.3f} m, limit {cfg.max_median_m:.3f} m)", index)
            wrong.append("did not converge")
            refused.append(b.T_cam_obj)
            continue
        if wrong and med > cfg.cloud_retry_median_ratio * first_med + 1e-3:
            wrong.append(f"fits the cloud worse than the first (median |sdf| {med:.4f} m "
                         f"against {first_med:.4f})")
            refused.append(b.T_cam_obj)
            continue
        best, extra = _on_support(tpl, best, support, pts, open_share,
                                  _base_seen(tpl, np.arange(len(valid)), valid), cfg)
        best, extra = _turn_by_view(tpl, best, extra, pts, view, cfg)
        why = _inconsistent(tpl, best, scored, score, max_back, max_see, view,
                            cfg.cloud_max_hidden if seen == 0 else None)
        if why is None:
            break
        if not wrong:
            first_med = med
        wrong.append(why)
        refused += [b.T_cam_obj, best.T_cam_obj]
    extra = _left_at_start(tpl, best, params, by_keypoints, pts, cfg, extra)
    used = [name for name, u in zip(tpl.keypoint_names, valid_r, strict=True) if u]
    depth_used = [name for name, u in zip(tpl.keypoint_names, valid, strict=True) if u]
    est = _estimate(tpl, det, best, T_world_cam, index, n, False, cloud_only=True,
                    rays_used=int(only.sum()),
                    **_unevidenced(tpl, best, pts, used, cfg, extra, view, depth_used))
    if shell:  # the shape is placed, its turn is not: a shell for the map alone
        est.extra["undecided"] = shell_turn
        return Skip(f"{shell} (placed as its shell for the map)", index, shell=est)
    return est
