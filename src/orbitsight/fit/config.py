"""Stage 4's configuration: everything ``fit_object`` uses (``FitConfig``, with its
presets per depth source, ``FitConfig.for_depth``), and what it returns for a detection
it places no model for (``Skip``)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from orbitsight.fit.bar import BarConfig
from orbitsight.fit.joint import JointConfig
from orbitsight.fit.plate import PlateConfig
from orbitsight.fit.pose import PoseConfig
from orbitsight.fit.rim import RimConfig
from orbitsight.fit.size import SizeConfig
from orbitsight.fit.support import SupportConfig
from orbitsight.structures import ObjectEstimate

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
    cloud_max_see_through: tuple[tuple[str, float], ...] = (("antenna_dish", 0.3),
                                                             ("grapple_fixture", 0.3))
    """(class, share): a cloud-only fit of the class whose camera-facing surface lies in
    front of the frame's depth on more than this share (the camera sees past it,
    ``fit.visibility.view_shares``) is wrong, and the next best brief fit is
    refined in its place.  Needs the frame's depth (``fit_object(depth=...)``).  On the
    RGB-D dishes of fr93202d, fr93203d and f293302d seen with no keypoint (every sixth
    frame), the true poses score 0.1-11 %; fits within 12 mm 0.3-34 %; fits 19-44 mm off
    11-22 %; fits 96-311 mm off 35-93 % (docs/fitting.md section 7).  The grapple
    fixture since the forty-third session: over every third frame of the 230 map runs,
    its placements seen with at most 2 keypoints (187) score over 30 % in 2 of the 157
    within 5 cm (both 2 cm off) and in 13 of the 30 farther (f4497603's fixture placed
    0.5-0.7 m off, from stereo depth 0.3 m in front of it beside a nearer blanket)."""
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
    shell_min_near_share: float = 0.9
    """A shell of ``cloud_shell`` is placed only where at least this share of its cloud
    lies within ``shell_near_m`` of its lod-0 shape (the capsule, which the shell decides;
    its valve, lugs and feed port are at a guessed roll); one whose cloud the shape does
    not explain is a skip, as without shells.  On every third frame of the 33 RGB-D map
    runs that had tank shells (forty-second session, docs/fitting.md section 7), of 309
    shells 177 lay within 30 mm of their tank: this keeps 175 of those and 63 of the 132
    others (the kept centres a median 9.1 mm off against 20.0, q90 111 against 240 mm);
    the fit's rms residual at 3 mm kept 131 and 45 (it counts the parts at the guessed
    roll); the exact-depth tanks of ``tests/fit`` hold 0.92-0.98.  Chosen on development
    data."""
    shell_near_m: float = 0.005
    """``shell_min_near_share``'s distance to the shape, metres."""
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
    outliers_behind_as_rays: tuple[str, ...] = ("grapple_fixture",)
    """Classes whose keypoints that RANSAC leaves out, where their lifted point lies behind
    where the RANSAC pose puts them, join the joint fit as rays
    (``fit.object._behind_as_rays``), not with the one-sided depth bound of a hidden
    keypoint: that bound pulls the model back onto the surface the lift read behind a
    thin part (a grapple fixture's 2 cm cam, lifted through a loose mask onto the plate
    or hull behind it, pulled S 30-40 % short with stereo: f3997101).  Over every sixth
    frame of 26 map runs, 20 of 721 keypoint fits change, grapple fixtures' parameters
    8.5 -> 2.1 % (stereo) and 5.1 -> 1.4 % (RGB-D) in the median of those, and ORU boxes'
    positions 13.6 -> 5.8 mm (stereo); boxes are not listed, because a partial rerun of
    their map runs fused them farther in 17 of 25 changed map objects (docs/fitting.md
    section 5)."""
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
    (``left_at_start``).  A solar panel cut by the image border with only its hinge-side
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

