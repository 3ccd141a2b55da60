"""Object keypoint similarity (OKS), catalog.md "Keypoint similarity" and the paper's 2.7.

OKS_i = exp(-d_i^2 / (2 s^2 k_i^2)) with d_i the image distance, s^2 the object's
segmented area in pixels and k_i = 2 sigma_i (sigma = 0.05 for every catalog
keypoint); the object's OKS is the mean over the ground-truth keypoints with v > 0.

The arithmetic follows pycocotools 2.0.11 ``COCOeval.computeOks`` exactly (the
reference, checked in tests/eval): the area gets ``np.spacing(1)`` added, and when
no ground-truth keypoint is visible every detected keypoint is scored by its
distance to the ground-truth box grown by its own size on each side (the
``[x - w, x + 2w] x [y - h, y + 2h]`` region), averaged over all k keypoints.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

#: catalog.md, "Keypoint similarity": sigma = 0.05 for every keypoint of every class.
KPT_OKS_SIGMA = 0.05

#: COCO-17 person sigmas (pycocotools ``Params.setKpParams``), for the COCO fixtures.
COCO17_SIGMAS = np.array([.26, .25, .25, .35, .35, .79, .79, .72, .72, .62, .62, 1.07, 1.07,
                          .87, .87, .89, .89]) / 10.0


def _sigmas(sigmas: float | Sequence[float] | np.ndarray, k: int) -> np.ndarray:
    s = np.asarray(sigmas, dtype=np.float64)
    if s.ndim == 0:
        return np.full(k, float(s))
    if s.shape != (k,):
        raise ValueError(f"sigmas must be a scalar or ({k},), got shape {s.shape}")
    return s


def _as_kp(kp: np.ndarray, name: str, need_v: bool) -> np.ndarray:
    a = np.asarray(kp, dtype=np.float64)
    if a.ndim == 1 and a.size % 3 == 0:
        a = a.reshape(-1, 3)  # flat COCO [x, y, v, ...]
    if a.ndim != 2 or a.shape[1] not in ((3,) if need_v else (2, 3)):
        want = "(k, 3)" if need_v else "(k, 2) or (k, 3)"
        raise ValueError(f"{name} must be {want} (or flat COCO), got shape {a.shape}")
    return a


def oks_matrix(
    kps_dt: np.ndarray,
    kps_gt: np.ndarray,
    areas_gt: np.ndarray,
    sigmas: float | Sequence[float] | np.ndarray = KPT_OKS_SIGMA,
    bboxes_gt: np.ndarray | None = None,
    permutations: Iterable[np.ndarray] | None = None,
) -> np.ndarray:
    """(D, G) float64 OKS of every detection against every ground-truth object.

    kps_dt: (D, k, 2) or (D, k, 3) detected pixels (a third column is ignored).
    kps_gt: (G, k, 3) ground-truth pixels and visibility v (v > 0 counts).
    areas_gt: (G,) segmented area in pixels (s^2).  sigmas: scalar or (k,).
    bboxes_gt: (G, 4) COCO [x, y, w, h]; needed only for ground truth with no
    visible keypoint (pycocotools' box-distance rule).
    permutations: keypoint orders (each (k,) int, detection re-indexed as
    ``kp_dt[perm]``) to take the best over; identity is always included.
    """
    dt = np.asarray(kps_dt, dtype=np.float64)
    gt = np.asarray(kps_gt, dtype=np.float64)
    if dt.ndim != 3 or dt.shape[2] not in (2, 3):
        raise ValueError(f"kps_dt must be (D, k, 2|3), got shape {dt.shape}")
    if gt.ndim != 3 or gt.shape[2] != 3:
        raise ValueError(f"kps_gt must be (G, k, 3) with visibility, got shape {gt.shape}")
    D, k = dt.shape[:2]
    G = gt.shape[0]
    if gt.shape[1] != k and G and D:
        raise ValueError(f"kps_dt has {k} keypoints, kps_gt {gt.shape[1]}")
    area = np.asarray(areas_gt, dtype=np.float64).reshape(-1)
    if area.shape != (G,):
        raise ValueError(f"areas_gt must be ({G},), got shape {area.shape}")
    if D == 0 or G == 0:
        return np.zeros((D, G))
    var = (2.0 * _sigmas(sigmas, k)) ** 2
    perms = [np.arange(k)]
    for p in permutations or ():
        p = np.asarray(p, dtype=np.int64)
        if p.shape != (k,) or sorted(p.tolist()) != list(range(k)):
            raise ValueError(f"a permutation must be a reordering of range({k}), got {p}")
        perms.append(p)

    vis = gt[:, :, 2] > 0                                  # (G, k)
    n_vis = vis.sum(axis=1)                                # (G,)
    if np.any(n_vis == 0):
        if bboxes_gt is None:
            raise ValueError("ground truth without a visible keypoint needs bboxes_gt "
                             "(pycocotools scores it by the distance to the grown box)")
        bb = np.asarray(bboxes_gt, dtype=np.float64).reshape(G, 4)
    out = np.zeros((D, G))
    for p in perms:
        xd, yd = dt[:, p, 0][:, None, :], dt[:, p, 1][:, None, :]      # (D, 1, k)
        dx = xd - gt[None, :, :, 0]
        dy = yd - gt[None, :, :, 1]
        if np.any(n_vis == 0):
            none = n_vis == 0
            x0 = (bb[:, 0] - bb[:, 2])[None, :, None]
            x1 = (bb[:, 0] + 2 * bb[:, 2])[None, :, None]
            y0 = (bb[:, 1] - bb[:, 3])[None, :, None]
            y1 = (bb[:, 1] + 2 * bb[:, 3])[None, :, None]
            bdx = np.maximum(0, x0 - xd) + np.maximum(0, xd - x1)
            bdy = np.maximum(0, y0 - yd) + np.maximum(0, yd - y1)
            dx[:, none] = bdx[:, none]
            dy[:, none] = bdy[:, none]
        e = (dx**2 + dy**2) / var / (area[None, :, None] + np.spacing(1)) / 2
        w = np.where(n_vis[:, None] > 0, vis, True)        # which keypoints count
        s = np.where(w[None], np.exp(-e), 0.0).sum(axis=2) / w.sum(axis=1)[None]
        out = np.maximum(out, s)
    return out


def oks(
    kp_dt: np.ndarray,
    kp_gt: np.ndarray,
    area: float,
    sigmas: float | Sequence[float] | np.ndarray = KPT_OKS_SIGMA,
    bbox_gt: Sequence[float] | None = None,
) -> float:
    """OKS of one detection against one ground-truth object, in [0, 1].

    kp_dt: (k, 2) or (k, 3) pixels; kp_gt: (k, 3) pixels and visibility (flat COCO
    lists are accepted too); area: s^2 in pixels; sigmas: scalar or (k,);
    bbox_gt: [x, y, w, h], used only when no ground-truth keypoint is visible.
    """
    dt = _as_kp(kp_dt, "kp_dt", need_v=False)
    gt = _as_kp(kp_gt, "kp_gt", need_v=True)
    if len(dt) != len(gt):
        raise ValueError(f"kp_dt has {len(dt)} keypoints, kp_gt {len(gt)}")
    bb = None if bbox_gt is None else np.asarray(bbox_gt, dtype=np.float64).reshape(1, 4)
    return float(oks_matrix(dt[None], gt[None], [area], sigmas, bb)[0, 0])


def oks_symmetric(
    kp_dt: np.ndarray,
    kp_gt: np.ndarray,
    area: float,
    permutations: Iterable[np.ndarray],
    sigmas: float | Sequence[float] | np.ndarray = KPT_OKS_SIGMA,
    bbox_gt: Sequence[float] | None = None,
) -> float:
    """The best OKS over keypoint orders (identity and each of ``permutations``).

    A permutation p re-indexes the detection, ``kp_dt[p]``; for the handrail's
    swap use ``keypoint_permutations("handrail")``.  Other arguments as ``oks``.
    """
    dt = _as_kp(kp_dt, "kp_dt", need_v=False)
    gt = _as_kp(kp_gt, "kp_gt", need_v=True)
    if len(dt) != len(gt):
        raise ValueError(f"kp_dt has {len(dt)} keypoints, kp_gt {len(gt)}")
    bb = None if bbox_gt is None else np.asarray(bbox_gt, dtype=np.float64).reshape(1, 4)
    return float(oks_matrix(dt[None], gt[None], [area], sigmas, bb, permutations)[0, 0])


def keypoint_permutations(cls: str | int) -> list[np.ndarray]:
    """Keypoint orders of a catalog class under its keypoint symmetries, identity first.

    Only symmetries whose ``applies_to`` holds 'keypoints' count (the handrail's
    π about z; the solar panel's flip is for poses only).
    """
    from orbitsight.catalog import get_template

    tpl = get_template(cls)
    names = tpl.keypoint_names
    perms = [np.arange(len(names))]
    for sym in tpl.symmetries:
        if "keypoints" not in sym.applies_to or sym.kind != "discrete":
            continue
        step = sym.keypoint_permutation(names)
        new = []
        for base in perms:
            p = base.copy()
            for _ in range((sym.order or 1) - 1):
                p = p[step]
                new.append(p.copy())
        perms += new
    uniq: list[np.ndarray] = []
    for p in perms:
        if not any(np.array_equal(p, q) for q in uniq):
            uniq.append(p)
    return uniq
