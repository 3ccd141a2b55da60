"""Stage 5a: per-frame object estimates fused into map objects in the world frame.

Each frame's ObjectEstimates (already in the world frame: the pipeline places
them with the telemetry's T_world_cam) are associated with the map's tracks by
class and world position (a gate scaled by the object's size) with the Hungarian
method; unassigned estimates start new tracks.  A track's pose is a robust
weighted mean on SE(3): translations and parameters by a MAD-trimmed weighted
mean, rotations by ``scipy.spatial.transform.Rotation.mean`` after each
observation is turned to the symmetry-equivalent nearest the current estimate
(the catalog's pose symmetries, discrete or continuous).  Observations are
weighted by score / range^2, because stereo depth error grows with the square of
the range.  A mounted class (a handrail, ``fit.support``) is fused on the part it
is seen by: its height comes first (from the frames that measured it, when
``min_measured`` did: ``ObjectEstimate.extra['unmeasured']`` marks the others), and
each observation's origin is moved onto that height with its bar kept where it
was seen before the translations are averaged.  A track whose positions follow a
line in time by more than the noise is *moving*: it is then predicted with a
constant velocity for association and reported from its recent observations, never
duplicated.  Tracks seen fewer than ``min_observations`` times do not enter the
output map.  A placement whose frame is known only up to a turn (a shell,
``fit.config.Skip.shell``: a solar panel seen with no keypoint, its hinge side a guess)
is turned to agree with the track's decided observations before the rotations are
averaged; a map object that only such placements made keeps the turn undecided
(``MapObject.undecided``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.transform import Rotation

from orbitsight.catalog import get_template
from orbitsight.eval.pose_error import symmetry_group
from orbitsight.fit.sides import keep_seen_sides, lower_bounds, turn_param_names, turn_sides
from orbitsight.fit.support import SUPPORT_PARAM, keep_seen_part
from orbitsight.map.types import UNDECIDED_TURNS, MapObject
from orbitsight.structures import ObjectEstimate

#: Cost given to pairs outside the gate (never chosen by the assignment).
_BIG = 1e6


@dataclass(frozen=True)
class FusionConfig:
    """Association and filtering of map objects."""

    min_observations: int = 2
    """Tracks seen in fewer frames do not enter the output map."""
    gate_size_factor: float = 0.5
    """Association gate radius as a multiple of the bounding-box diagonal of the
    track's fused model (``ObjectFusion._gate``)."""
    gate_min_m: float = 0.10
    """Smallest association gate radius, metres."""
    param_cost_weight: float = 0.5
    """Weight of the mean relative parameter difference in the association cost
    (the position term is distance / gate, in [0, 1])."""
    trim_mads: float = 3.0
    """Observations farther than this many scaled MADs from the median are left out
    of a mean (translations per axis, parameters, rotation angles)."""
    trim_floor_m: float = 0.01
    """Smallest trimming radius for translations and parameters, metres."""
    trim_floor_deg: float = 5.0
    """Smallest trimming radius for rotations, degrees."""
    range_power: float = 2.0
    """Observation weight = score / range^range_power (range in metres, at least 0.3)."""
    motion_min_m: float = 0.02
    """A track is moving only if its fitted displacement over its span exceeds this ..."""
    motion_min_deg: float = 8.0
    """... or its fitted turn over its span exceeds this (degrees) ..."""
    motion_sigmas: float = 4.0
    """... and that many times the scatter about the fitted line."""
    motion_min_obs: int = 5
    """Observations needed before a track may be declared moving."""
    window: int = 8
    """Recent observations a moving track is predicted from for association (carried
    to the frame by the fitted motion)."""
    carry_frames: float = 8.0
    """A moving track's pose is the weighted mean of its observations of the last
    3 x this many frames carried to its last frame by the fitted motion, each weight
    divided by 1 + (dt / this)^2, dt the frames carried: the error of a carried pose
    grows with dt, and a fixed window of recent observations carried stale ones
    across a gap (f593601d: a tank seen in frames 0-33 and 59, fused 23.8 mm off from
    the 8 observations before 59, 8.8 mm so; older ones, many, would outvote the new
    in the trimming's median; docs/map.md)."""
    merge_duplicates: bool = True
    """At output, merge same-class tracks closer than ``merge_gate_scale`` gates that
    were never seen in the same frame (a track split by a bad early estimate)."""
    merge_gate_scale: float = 1.5
    """Merge radius as a multiple of the association gate of the smaller of the two
    tracks (``ObjectFusion._merged``)."""
    min_measured: int = 10
    """A parameter that some observations did not measure (``Observation.unmeasured``)
    is the mean of those that did when there are at least this many, else of all: a
    handrail's height from a stereo surface is off by 1-2 cm now and then, and the
    median of a few such does not leave them out (map92003: 6 of 53, median 15 mm
    low; map60: 36 of 60, 2 mm)."""
    part_min_measured: tuple[tuple[str, str, int], ...] = (
        ("antenna_dish", "F", 5), ("grapple_fixture", "S", 5), ("solar_panel", "T", 3))
    """(class, parameter, count): ``min_measured`` for a parameter that a frame measures
    only where it saw one part (``FitConfig.part_evidence``: a dish's feed, a grapple
    fixture's knob).  A frame that did not see the part holds the fit's start, a guess
    that says nothing, so a few frames that saw the part outweigh any number of
    guesses.  Over the 92 map runs of the twenty-eighth session the frames that measured
    F or S were off by a median of at most 22 mm in every track with 5 or more of them
    (2, 2 and 12 mm in the three with 5-9), while the 51 guesses of f2195203's dish
    (F 0.425, the catalog's middle) outvoted its 9 measured frames (F 54 mm short, its
    feed an obstacle); the three tracks with one measured frame were 1, 79 and 187 mm
    off in it (docs/map.md, *Fusion*).  A solar panel's T likewise: an outline fit that
    did not see an edge face from the side holds the catalog's middle
    (``fit.plate.measure_thickness``), and the sensor frames that measured it are within
    a millimetre or two."""
    bound_quantile: float = 0.9
    """A parameter that is a lower bound in some observations (a plate's side out of
    view, ``Observation.open_sides``) and measured in fewer than ``min_measured`` is at
    least this quantile of those bounds."""
    bound_trim: bool = True
    """When the observations that bound such a parameter are at most
    ``bound_trim_ratio`` times as many as those that measured it (two or more), a bound
    beyond the measured ones' spread (their median + ``trim_mads`` scaled MADs, at least
    ``trim_floor_m``) is left out before the quantile: a fit's overshoot, not a size
    seen.  f3496601's tank, C measured 0.355-0.439 in 9 frames (true 0.368) and bounded
    at 0.114, 0.349 and 0.592 in 3 with a dome out of view, fused at 0.543 without it,
    0.400 with it.  Where the bounds far outnumber the measurements they stand:
    f1594601's rail, A measured 0.598 (28 % short) in 6 frames and bounded near the
    truth in 47 (docs/map.md, *Fusion*)."""
    bound_trim_ratio: float = 2.0
    """``bound_trim``'s limit on bounding over measuring observations.  f3997102's nearly
    spherical tank (true C 0.002): C measured 0-0.03 in 9 frames, bounded at 0-0.32 in
    15 with a dome out of view; with 1 the 15 stood untrimmed and the fused C was their
    0.9 quantile, 0.31, the tank 155 mm off; with 2, C 0.002.  Replayed over the 200 map
    runs (``scripts/fusion_replay.py``) 2 and 4 move that map object alone; no limit at
    all also trims f1594601's rail (47 bounds near the truth against 6 measured frames
    28 % short) and loses its gain per map object (docs/map.md, *Fusion*)."""
    bound_middle: bool = True
    """In the output map (``ObjectFusion.objects``), a parameter that no observation
    measured and some hold as a lower bound is at least the catalog range's middle (its
    seen side kept where it was seen): the bound says the target is at least that
    large, and nothing of the part never seen.  Not in the estimates that associate
    each frame and explain its depth (``current``): there a rail guessed at 0.6 m took
    the observations of its 0.88 m neighbour 25 cm away (f1294301d).  Scored on the map
    runs (fortieth session, docs/map.md, *Fusion*)."""
    shell_max_spread_m: float = 0.03
    """A map object that only shells made (``MapObject.undecided``) enters the output map
    only where its observations agree on where it is: the spread of their positions
    (the norm of ``pose_std``'s translation part) at most this.  Shells that disagree by
    more are no evidence of the target: over the map runs the five RGB-D tanks whose
    shells spread 4-16 cm lay 20-434 mm off, the two within 4 mm 1-6 mm off, and the one
    panel over 3 cm (3.4) 79 mm off (forty-first session, docs/map.md, *Fusion*,
    *Shells*)."""
    grow_only_sides: tuple[str, ...] = ("solar_panel",)
    """Classes whose observations seen in part are moved onto the fused parameters only
    where those are larger than the extent seen (``fit.sides.keep_seen_sides``'s
    ``grow_only``): a fused length below it would shrink the panel from its open side
    and pull its centre back.  f1995003d's moving panel, seen in part in its last 12
    frames at L 1.42-1.44 (true 1.40) while the frames that measured it gave 1.35, was
    fused 87 mm off that way, 52 mm without.  Replayed over the 116 map runs
    (``scripts/fusion_replay.py``), fused panel positions moved in 22 map objects, 18
    nearer their targets (median over all fused panels 26.7 -> 23.7 mm); fuel tanks,
    whose open-end extents overshoot more, got worse in 6 of 8 the same way (f1494501's
    4.3 -> 8.3 mm) and are left out (docs/map.md, *Fusion*)."""


@dataclass(frozen=True)
class Motion:
    """A track's constant-velocity motion, world frame."""

    velocity: np.ndarray
    """(3,) float64 metres per frame."""
    omega: np.ndarray
    """(3,) float64 rotation vector per frame (world axes, about the object origin)."""


@dataclass
class Observation:
    """One frame's estimate of a track, world frame."""

    frame: int
    T_world_obj: np.ndarray
    """(4, 4) float64."""
    params: dict[str, float]
    score: float
    weight: float
    """Fusion weight (score / range^p)."""
    unmeasured: frozenset[str] = frozenset()
    """Parameters the fit did not measure (``ObjectEstimate.extra['unmeasured']``: a
    mounted class's height with neither its base nor a surface seen, a plate's length
    or width with a side out of view)."""
    open_sides: frozenset[str] = frozenset()
    """The sides of a target seen in part that were not seen
    (``ObjectEstimate.extra['open_sides']``: ``fit.plate``, ``fit.bar``): its parameters
    along them are lower bounds, and its sides seen stay where they were seen when the
    fused parameters move them."""
    guessed_sides: frozenset[str] = frozenset()
    """The sides away from the points seen along a parameter the fit left at its guess
    (``ObjectEstimate.extra['guessed_sides']``, ``fit.evidence.left_at_start``): the side
    seen stays where it was seen when the fused parameter moves it, as for
    ``open_sides``, but the guess is no lower bound."""
    undecided: str = ""
    """The turn of the frame the fit guessed (``ObjectEstimate.extra['undecided']``, a key
    of ``UNDECIDED_TURNS``; '' for a decided estimate)."""

    def turned(self, turn: np.ndarray, class_name: str) -> Observation:
        """This observation with the frame turned by (3, 3) ``turn`` (one of its
        ``UNDECIDED_TURNS``) about its origin: the names of its open and guessed sides
        follow the axes, and so do the parameters measured along them (a quarter turn
        swaps a panel's L and W, and their names in ``unmeasured``)."""
        T = np.array(self.T_world_obj, np.float64, copy=True)
        T[:3, :3] = T[:3, :3] @ turn
        names = turn_param_names(class_name, turn)
        return replace(self, T_world_obj=T,
                       params={names.get(k, k): v for k, v in self.params.items()},
                       unmeasured=frozenset(names.get(n, n) for n in self.unmeasured),
                       open_sides=turn_sides(turn, self.open_sides),
                       guessed_sides=turn_sides(turn, self.guessed_sides))


@lru_cache(maxsize=64)
def _diagonal(class_name: str, params_key: tuple) -> float:
    b = get_template(class_name).instantiate(dict(params_key), lod=0).bounds
    return float(np.linalg.norm(b[1] - b[0]))


def object_diagonal(class_name: str, params: dict[str, float]) -> float:
    """Bounding-box diagonal (m) of the class's lod-0 model at ``params``."""
    key = tuple(sorted((k, round(float(v), 3)) for k, v in params.items()))
    return _diagonal(class_name, key)


def align_to_symmetry(R_obs: np.ndarray, R_ref: np.ndarray, symmetries=()) -> np.ndarray:
    """The symmetry-equivalent of (3, 3) ``R_obs`` nearest ``R_ref`` (geodesic angle);
    (N, 3, 3) ``R_obs`` gives (N, 3, 3), each aligned on its own.

    Discrete pose symmetries S give R_obs @ S; a continuous one about the object
    axis a gives R_obs @ Rot(a, theta) with theta in closed form: it maximises
    trace(R_ref^T R_obs Rot(a, theta)) = c + A sin(theta) - B cos(theta)... (below).
    Ties go to the first candidate (identity first).
    """
    R_obs = np.asarray(R_obs, np.float64)
    Rs = R_obs[None] if R_obs.ndim == 2 else R_obs
    syms = [s for s in (symmetries or ()) if "pose" in s.applies_to]
    cont = [s for s in syms if s.kind == "continuous"]
    cands = []
    for S in symmetry_group(syms):
        R = Rs @ S
        if cont:
            k = cont[0].axis_vector
            Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
            M = R_ref.T @ R
            # trace(M Rot) = tr(M) + sin(t) tr(M K) + (1 - cos(t)) tr(M K^2)
            a = np.einsum("nij,ji->n", M, Kx)
            b = np.einsum("nij,ji->n", M, Kx @ Kx)
            t = np.arctan2(a, -b)[:, None, None]
            R = R @ (np.eye(3) + np.sin(t) * Kx + (1 - np.cos(t)) * (Kx @ Kx))
        cands.append(R)
    C = np.stack(cands)  # (G, N, 3, 3)
    best = np.argmax(np.einsum("ij,gnij->gn", R_ref, C), axis=0)  # trace(R_ref^T R)
    out = C[best, np.arange(len(Rs))]
    return out[0] if R_obs.ndim == 2 else out


def robust_mean(values: np.ndarray, weights: np.ndarray, trim: float,
                floor: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted mean of (N, D) ``values`` without outliers, per column.

    Returns (mean (D,), std (D,), inlier (N,) bool): rows farther than
    max(trim * 1.4826 * MAD, floor) from the median in any column are left out.
    """
    v = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    w = np.asarray(weights, dtype=np.float64)
    med, radius = _trim_band(v, trim, floor)
    ok = np.all(np.abs(v - med) <= radius, axis=1)
    if not ok.any():
        ok[:] = True
    wi = w[ok] / w[ok].sum()
    mean = wi @ v[ok]
    std = np.sqrt(wi @ (v[ok] - mean) ** 2) if ok.sum() > 1 else np.full(v.shape[1], np.nan)
    return mean, std, ok


def _trim_band(v: np.ndarray, trim: float, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Per column of (N, D) ``v``: the median and the radius max(trim * 1.4826 * MAD,
    floor) about it that ``robust_mean`` keeps."""
    med = np.median(v, axis=0)
    mad = 1.4826 * np.median(np.abs(v - med), axis=0)
    return med, np.maximum(trim * mad, floor)


def mean_rotation(Rs: np.ndarray, weights: np.ndarray, symmetries, cfg: FusionConfig,
                  iterations: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Weighted, symmetry-aware, trimmed mean of (N, 3, 3) rotations.

    Returns (R (3, 3), std (3,) rad: rotation-vector spread about the mean)."""
    w = np.asarray(weights, dtype=np.float64)
    ref = Rs[int(np.argmax(w))]
    ok = np.ones(len(Rs), bool)
    aligned = Rs
    for _ in range(iterations):
        aligned = align_to_symmetry(Rs, ref, symmetries)
        ang = np.linalg.norm(Rotation.from_matrix(aligned @ ref.T).as_rotvec(), axis=1)
        mad = 1.4826 * np.median(ang)
        ok = ang <= max(cfg.trim_mads * mad, np.radians(cfg.trim_floor_deg))
        if not ok.any():
            ok[:] = True
        ref = Rotation.from_matrix(aligned[ok]).mean(weights=w[ok]).as_matrix()
    dev = Rotation.from_matrix(aligned[ok] @ ref.T).as_rotvec()
    std = dev.std(axis=0) if ok.sum() > 1 else np.full(3, np.nan)
    return ref, std


@dataclass
class Track:
    """A map object's observations and its current estimate (the only mutable state)."""

    id: int
    class_name: str
    category_id: int
    observations: list[Observation] = field(default_factory=list)
    _cache: tuple | None = field(default=None, repr=False)
    _motion: tuple | None = field(default=None, repr=False)

    @property
    def frames(self) -> set[int]:
        return {o.frame for o in self.observations}

    def positions(self) -> tuple[np.ndarray, np.ndarray]:
        """(N,) frames and (N, 3) world positions of the observations."""
        return (np.array([o.frame for o in self.observations], dtype=np.float64),
                np.stack([o.T_world_obj[:3, 3] for o in self.observations]))

    def motion(self, cfg: FusionConfig) -> Motion | None:
        """The track's constant-velocity motion if it moves beyond its noise, else None.

        Positions and rotations (as world-frame rotation vectors about the best-weighted
        observation, symmetry-aligned) are fitted by lines in time; the track moves when
        the fitted displacement or turn over its span exceeds both a floor and
        ``motion_sigmas`` times the scatter about the line."""
        if self._motion is not None and self._motion[0] == len(self.observations):
            return self._motion[1]
        mot = self._fit_motion(cfg)
        self._motion = (len(self.observations), mot)
        return mot

    def _fit_motion(self, cfg: FusionConfig) -> Motion | None:
        if len(self.observations) < cfg.motion_min_obs:
            return None
        t, p = self.positions()
        span = t.max() - t.min()
        if span < 2:
            return None
        syms = get_template(self.class_name).symmetries
        decided = self._decided(self.observations)
        ref = decided[int(np.argmax([o.weight for o in decided]))]
        R_ref = ref.T_world_obj[:3, :3]
        Rs = np.stack([o.T_world_obj[:3, :3] for o in decided])
        rv = Rotation.from_matrix(align_to_symmetry(Rs, R_ref, syms) @ R_ref.T).as_rotvec()
        A = np.stack([np.ones_like(t), t], axis=1)
        moving = False
        coefs = []
        for y, floor in ((p, cfg.motion_min_m), (rv, np.radians(cfg.motion_min_deg))):
            # gross outliers (a flipped single-frame pose) are left out of the line fit
            r = np.linalg.norm(y - np.median(y, axis=0), axis=1)
            ok = r <= max(4 * np.median(r), floor)
            coef, *_ = np.linalg.lstsq(A[ok], y[ok], rcond=None)
            noise = 1.4826 * np.median(np.linalg.norm(y[ok] - A[ok] @ coef, axis=1))
            moving |= float(np.linalg.norm(coef[1]) * span) > max(floor, cfg.motion_sigmas * noise)
            coefs.append(coef[1])
        return Motion(coefs[0], coefs[1]) if moving else None

    def _carried(self, obs: list[Observation], frame: int, mot: Motion | None, syms):
        """Observations' (N, 3) positions and (N, 3, 3) rotations carried to ``frame``."""
        tr = np.stack([o.T_world_obj[:3, 3] for o in obs])
        Rs = np.stack([o.T_world_obj[:3, :3] for o in obs])
        if mot is None:
            return tr, Rs
        dt = frame - np.array([o.frame for o in obs], dtype=np.float64)
        spin = Rotation.from_rotvec(np.outer(dt, mot.omega)).as_matrix()
        return tr + np.outer(dt, mot.velocity), spin @ Rs

    def predict(self, frame: int, cfg: FusionConfig) -> np.ndarray:
        """(3,) expected world position at ``frame``."""
        mot = self.motion(cfg)
        if mot is not None:
            tr, _ = self._carried(self.observations[-cfg.window:], frame, mot, ())
            return tr.mean(axis=0)
        return self.estimate(cfg).T_world_obj[:3, 3]

    def estimate(self, cfg: FusionConfig, output: bool = False) -> MapObject:
        """The fused map object from the observations so far (cached until the next one);
        ``output``: as the output map gives it (``FusionConfig.bound_middle``)."""
        middle = output and cfg.bound_middle
        key = (len(self.observations), self.observations[-1].frame, id(cfg), middle)
        if self._cache is None or self._cache[0] != key:
            self._cache = (key, self._estimate(cfg, middle))
        return self._cache[1]

    def _estimate(self, cfg: FusionConfig, middle: bool = False) -> MapObject:
        mot = self.motion(cfg)
        # parameters from all observations (the object's size does not change); a
        # moving track's pose from its recent ones carried to its last frame, the ones
        # carried farther weighted down (FusionConfig.carry_frames)
        aligned = self._decided(self.observations)
        names = list(aligned[0].params)
        p_mean, p_std = self._params(aligned, names, cfg, middle)
        fused = dict(zip(names, map(float, p_mean), strict=True))
        last = self.observations[-1].frame
        obs = [self._rebased(o, fused, cfg) for o in aligned
               if mot is None or last - o.frame <= 3 * cfg.carry_frames]
        w = np.array([o.weight for o in obs])
        if mot is not None:
            dt = last - np.array([o.frame for o in obs], dtype=np.float64)
            w = w / (1.0 + (dt / cfg.carry_frames) ** 2)
        syms = get_template(self.class_name).symmetries
        tr, Rs = self._carried(obs, last, mot, syms)
        t_mean, t_std, _ = robust_mean(tr, w, cfg.trim_mads, cfg.trim_floor_m)
        R, r_std = mean_rotation(Rs, w, syms, cfg)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t_mean
        bounds = self._lower_bounds(aligned, names)
        guessed = tuple(n for n in names if n not in bounds
                        and all(n in o.unmeasured for o in aligned))
        ranges = get_template(self.class_name).param_ranges
        for n in guessed:  # a guess is as uncertain as the catalog's range allows
            p_std[names.index(n)] = (ranges[n][1] - ranges[n][0]) / np.sqrt(12.0)
        return MapObject(
            id=self.id, class_name=self.class_name, category_id=self.category_id,
            score=float(np.mean([o.score for o in self.observations])),
            observations=len(self.frames),
            params=fused,
            T_world_obj=T, pose_std=np.concatenate([r_std, t_std]),
            param_std=dict(zip(names, map(float, p_std), strict=True)),
            first_frame=self.observations[0].frame, last_frame=last, moving=mot is not None,
            lower_bounds=bounds, unmeasured=guessed,
            undecided=min((o.undecided for o in self.observations), key=_turns))

    def _decided(self, obs: list[Observation]) -> list[Observation]:
        """``obs`` with each undecided observation (``Observation.undecided``) turned by
        the one of its turns (or none) that brings it nearest the most decided
        observation (fewest turns left open, then the best-weighted), under the class's
        symmetries: the observations that saw how the target is turned decide it for
        those that could not."""
        if not any(o.undecided for o in obs):
            return obs
        ref = min(obs, key=lambda o: (_turns(o.undecided), -o.weight))
        R_ref = ref.T_world_obj[:3, :3]
        tpl = get_template(self.class_name)
        group = np.stack(symmetry_group(tpl.symmetries))  # (G, 3, 3)
        out = []
        for o in obs:
            if o.undecided and o is not ref:
                turns, maps, which = _turn_set(self.class_name, o.undecided)
                # a turn that carries a size out of the catalog's range is no way to see it
                fits = [_in_ranges({n.get(p, p): v for p, v in o.params.items()},
                                   tpl.param_ranges) for n in maps]
                ok = np.array([fits[j] for j in which])
                ok[0] = True  # the placement as it was made
                # the turn whose rotation lies nearest R_ref under the class's symmetries
                # S: the largest trace(R_ref^T R T S), the smallest geodesic angle
                C = np.einsum("ij,njk,gkl->ngil", o.T_world_obj[:3, :3], turns, group)
                score = np.where(ok, np.einsum("il,ngil->ng", R_ref, C).max(axis=1), -np.inf)
                k = int(np.argmax(score))
                if k:
                    o = o.turned(turns[k], self.class_name)
            out.append(o)
        return out

    def _lower_bounds(self, obs: list[Observation], names: list[str]) -> tuple[str, ...]:
        """Parameters that every observation of ``obs`` holds as a lower bound."""
        bounds = [lower_bounds(self.class_name, o.open_sides) for o in obs]
        return tuple(n for n in names if all(n in b for b in bounds))

    def _params(self, obs: list[Observation], names: list[str], cfg: FusionConfig,
                middle: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(mean, std) per parameter over all observations; a parameter that some
        observations did not measure (``Observation.unmeasured``) from the others when
        there are ``cfg.min_measured`` of them (``cfg.part_min_measured`` for a part's),
        and, where some observations hold it as a lower bound
        (``Observation.open_sides``), at least ``cfg.bound_quantile`` of those bounds
        (of those within the measured ones' spread where ``cfg.bound_trim`` applies);
        with ``middle``, one that only bounds hold at least the catalog range's middle."""
        pv = np.array([[o.params[n] for n in names] for o in obs])
        w = np.array([o.weight for o in obs])
        mean, std, _ = robust_mean(pv, w, cfg.trim_mads, cfg.trim_floor_m)
        least_seen = {p: k for c, p, k in cfg.part_min_measured if c == self.class_name}
        for j, n in enumerate(names):
            seen = np.array([n not in o.unmeasured for o in obs])
            if seen.sum() >= least_seen.get(n, cfg.min_measured) and not seen.all():
                m, s, _ = robust_mean(pv[seen, j], w[seen], cfg.trim_mads, cfg.trim_floor_m)
                mean[j], std[j] = m[0], s[0]
                continue
            bound = np.array([n in lower_bounds(self.class_name, o.open_sides)
                              for o in obs])
            if not bound.any():
                continue
            bounds = pv[bound, j]
            if (cfg.bound_trim and 2 <= seen.sum()
                    and bound.sum() <= cfg.bound_trim_ratio * seen.sum()):
                med, radius = _trim_band(pv[seen, j], cfg.trim_mads, cfg.trim_floor_m)
                bounds = bounds[bounds <= med + radius]
            # the object is at least as large as most of its bounds
            least = float(np.quantile(bounds, cfg.bound_quantile)) if len(bounds) else -np.inf
            if seen.any():
                m, s, _ = robust_mean(pv[seen, j], w[seen], cfg.trim_mads, cfg.trim_floor_m)
                mean[j], std[j] = max(m[0], least), s[0]
            else:
                mean[j] = least
                if middle:  # at least the middle, as uncertain as the range above the bound
                    lo, hi = get_template(self.class_name).param_ranges[n]
                    mean[j] = max(least, 0.5 * (lo + hi))
                    std[j] = (hi - min(max(least, lo), hi)) / np.sqrt(12.0)
        return mean, std

    def _rebased(self, o: Observation, params: dict[str, float],
                 cfg: FusionConfig) -> Observation:
        """``o`` at the fused parameters with the part it saw kept where it saw it: a
        mounted class's bar (a handrail's) stays, its origin moves onto the fused height
        (by that height's error for a frame that measured it, by the fit's guess less
        the fused height for one that did not: ``Observation.unmeasured``); the sides of
        a target seen in part stay where they were seen (``Observation.open_sides``,
        ``fit.sides.keep_seen_sides``; for ``cfg.grow_only_sides`` only where the fused
        size is larger than the part seen)."""
        T = o.T_world_obj
        if o.open_sides:
            T = keep_seen_sides(self.class_name, T, o.params, params, o.open_sides,
                                grow_only=self.class_name in cfg.grow_only_sides)
        if o.guessed_sides:  # a guess is no extent seen: moved whether it grows or not
            T = keep_seen_sides(self.class_name, T, o.params, params, o.guessed_sides)
        spec = SUPPORT_PARAM.get(self.class_name)
        if spec is not None:
            T = keep_seen_part(self.class_name, T, o.params[spec.param], params[spec.param])
        if T is o.T_world_obj:
            return o
        return replace(o, T_world_obj=T)


class ObjectFusion:
    """Associates each frame's estimates with tracks and keeps the tracks."""

    def __init__(self, cfg: FusionConfig = FusionConfig(), ids: itertools.count | None = None):
        self.cfg = cfg
        self.tracks: list[Track] = []
        self._ids = ids if ids is not None else itertools.count(1)

    def _gate(self, track: Track) -> float:
        """Association radius: from the track's fused size, not its last observation's,
        which for a target seen in part is the part (f1294301d: a handrail's last
        estimate 0.41 m of its 0.88 m gave a 0.22 m gate, and its next partial estimate,
        0.25 m off the track, started a second track)."""
        params = track.estimate(self.cfg).params
        return max(self.cfg.gate_min_m,
                   self.cfg.gate_size_factor * object_diagonal(track.class_name, params))

    def _observation(self, frame: int, e: ObjectEstimate) -> Observation:
        rng = max(float(np.linalg.norm(e.T_cam_obj[:3, 3])), 0.3)
        return Observation(
            frame, np.asarray(e.T_world_obj, np.float64), dict(e.params), float(e.score),
            float(e.score) / rng ** self.cfg.range_power,
            frozenset(e.extra.get("unmeasured", ())),
            frozenset(e.extra.get("open_sides", ())),
            frozenset(e.extra.get("guessed_sides", ())),
            str(e.extra.get("undecided", "")))

    def cost_matrix(self, frame: int, estimates: list[ObjectEstimate]) -> np.ndarray:
        """(E, T) association costs; _BIG outside the gate or across classes.  An
        estimate's position is compared after it is rebased onto the track's fused
        parameters (``Track._rebased``): a target seen in part has its centre in the
        middle of the part, off the whole object's by half of what was not seen."""
        return self._costs(frame, estimates, [self._observation(frame, e) for e in estimates])

    def _costs(self, frame: int, estimates: list[ObjectEstimate],
               obs: list[Observation]) -> np.ndarray:
        C = np.full((len(estimates), len(self.tracks)), _BIG)
        for j, tr in enumerate(self.tracks):
            if frame in tr.frames:
                continue
            pos, gate = tr.predict(frame, self.cfg), self._gate(tr)
            fused = tr.estimate(self.cfg).params
            ref = tr.observations[-1].params
            for i, e in enumerate(estimates):
                if e.class_name != tr.class_name:
                    continue
                at = tr._rebased(obs[i], fused, self.cfg).T_world_obj[:3, 3]
                d = float(np.linalg.norm(at - pos))
                if d > gate:
                    continue
                rel = np.mean([abs(e.params[k] - v) / max(abs(v), 1e-3) for k, v in ref.items()])
                C[i, j] = d / gate + self.cfg.param_cost_weight * rel
        return C

    def update(self, frame: int, estimates: list[ObjectEstimate]) -> list[int]:
        """Fuse one frame's estimates; returns the track id each estimate went to."""
        obs = [self._observation(frame, e) for e in estimates]
        C = self._costs(frame, estimates, obs)
        assigned: dict[int, int] = {}
        if C.size:
            rows, cols = linear_sum_assignment(C)
            assigned = {int(r): int(c) for r, c in zip(rows, cols, strict=True) if C[r, c] < _BIG}
        out = []
        for i, e in enumerate(estimates):
            if i in assigned:
                tr = self.tracks[assigned[i]]
            else:
                tr = Track(next(self._ids), e.class_name, e.category_id)
                self.tracks.append(tr)
            tr.observations.append(obs[i])
            out.append(tr.id)
        return out

    def _merged(self) -> list[Track]:
        tracks = sorted(self.tracks, key=lambda t: -len(t.observations))
        if not self.cfg.merge_duplicates:
            return tracks
        kept: list[Track] = []
        for tr in tracks:
            pos = tr.estimate(self.cfg).T_world_obj[:3, 3]
            for k in kept:
                if (k.class_name == tr.class_name and not (k.frames & tr.frames)
                        and np.linalg.norm(k.estimate(self.cfg).T_world_obj[:3, 3] - pos)
                        < self.cfg.merge_gate_scale * min(self._gate(k), self._gate(tr))):
                    k.observations = sorted(k.observations + tr.observations,
                                            key=lambda o: o.frame)
                    break
            else:
                kept.append(Track(tr.id, tr.class_name, tr.category_id, list(tr.observations)))
        return kept

    def objects(self, min_observations: int | None = None) -> list[MapObject]:
        """The map objects seen at least ``min_observations`` times (default: the config's),
        those only shells made where they agree (``FusionConfig.shell_max_spread_m``)."""
        n = self.cfg.min_observations if min_observations is None else min_observations
        out = [t.estimate(self.cfg, output=True) for t in self._merged() if len(t.frames) >= n]
        return [o for o in out if not o.undecided
                or np.linalg.norm(o.pose_std[3:]) <= self.cfg.shell_max_spread_m]

    def current(self) -> list[MapObject]:
        """Every track's estimate, seen once included (for explaining depth in this frame)."""
        return [t.estimate(self.cfg) for t in self.tracks]


def _turns(undecided: str) -> int:
    """How many turns of the frame an observation's ``undecided`` leaves open (0: decided)."""
    return len(UNDECIDED_TURNS.get(undecided, ()))


@lru_cache(maxsize=32)
def _turn_set(class_name: str, undecided: str) -> tuple[np.ndarray, list[dict], list[int]]:
    """The identity and the ``UNDECIDED_TURNS`` of ``undecided`` as (K, 3, 3); the distinct
    renamings of ``class_name``'s parameters they make (``turn_param_names``); and for
    each turn the index of its renaming (a tank's rolls and ends rename none)."""
    turns = np.stack([np.eye(3), *UNDECIDED_TURNS[undecided]])
    maps: list[dict] = []
    which = []
    for t in turns:
        m = turn_param_names(class_name, t)
        if m not in maps:
            maps.append(m)
        which.append(maps.index(m))
    return turns, maps, which


def _in_ranges(params: dict[str, float], ranges: dict[str, tuple[float, float]]) -> bool:
    """Whether every parameter lies inside its catalog range (to a micrometre)."""
    return all(ranges[k][0] - 1e-6 <= v <= ranges[k][1] + 1e-6 for k, v in params.items()
               if k in ranges)
