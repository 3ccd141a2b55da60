"""Stage 4b: template parameters from face lengths between keypoints (paper, 2.8).

The pairs used are derived from the template itself: the distance between
keypoints i and j is differentiated numerically with respect to every
parameter at mid-range, and a pair is *informative* for the parameters its
distance depends on (oru_box c000-c100 -> L; fuel_tank lug_a-lug_b -> R, as
2R + 0.06; handrail foot_a-foot_b -> A; pairs such as a box diagonal tie two or
three parameters).  All informative pairs between lifted keypoints are solved
together: a bounded robust least-squares fit of the template distances to the
observed ones, so single-parameter pairs act as direct face lengths and mixed
pairs add what they can.  Parameters no pair measures keep their initial value
or are measured on the refined cloud (``size_from_cloud``: the antenna's dish
diameter from the rim radius); the joint fit then refines all of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.optimize import least_squares

from orbitsight.catalog import get_template
from orbitsight.catalog.template import Template


@dataclass(frozen=True)
class SizeConfig:
    """Face-length size estimation."""

    derivative_tol: float = 1e-3
    """|d distance / d param| below this means the pair does not measure the parameter."""
    loss_scale_m: float = 0.01
    """Soft-L1 scale of the distance residuals, metres."""
    min_sensitivity: float = 0.3
    """A parameter counts as measured when the summed |d distance / d param| over the
    pairs used reaches this."""


@dataclass(frozen=True)
class PairTable:
    """Informative keypoint pairs of one template."""

    pairs: np.ndarray
    """(M, 2) int64 keypoint indices i < j."""
    jacobian: np.ndarray
    """(M, P) float64 d distance / d parameter at mid-range, template parameter order."""


def _clip(tpl: Template, values: np.ndarray) -> dict[str, float]:
    lo, hi = np.array([tpl.param_ranges[n] for n in tpl.param_names]).T
    return {n: float(v) for n, v in zip(tpl.param_names, np.clip(values, lo, hi), strict=True)}


@lru_cache(maxsize=32)
def keypoint_basis(class_name: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(k, 3) offset and (P, k, 3) slopes when the template's keypoints are affine in
    its parameters (every catalog class: positions such as C/2 + R + 0.06), checked
    at a second point; None otherwise (then ``keypoints_at`` is used)."""
    tpl = get_template(class_name)
    names = tpl.param_names
    x0 = np.array([tpl.default_params()[n] for n in names])
    k0 = tpl.keypoints_at(dict(zip(names, x0, strict=True)))
    slopes = []
    for q in range(len(names)):
        x = x0.copy()
        x[q] += 0.01
        slopes.append((tpl.keypoints_at(dict(zip(names, x, strict=True))) - k0) / 0.01)
    S = np.array(slopes).reshape(len(names), *k0.shape)
    offset = k0 - np.tensordot(x0, S, axes=1)
    lo, hi = np.array([tpl.param_ranges[n] for n in names]).T
    x1 = lo + 0.3 * (hi - lo)
    if not np.allclose(offset + np.tensordot(x1, S, axes=1),
                       tpl.keypoints_at(dict(zip(names, x1, strict=True))), atol=1e-9):
        return None
    return offset, S


def keypoints_fast(tpl: Template, values: np.ndarray) -> np.ndarray:
    """(k, 3) template keypoints at parameter vector (P,) (template order), object frame."""
    basis = keypoint_basis(tpl.name)
    if basis is None:
        return tpl.keypoints_at(_clip(tpl, values))
    return basis[0] + np.tensordot(np.asarray(values, np.float64), basis[1], axes=1)


def _pair_distances(tpl: Template, values: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    kp = keypoints_fast(tpl, values)
    return np.linalg.norm(kp[pairs[:, 0]] - kp[pairs[:, 1]], axis=1)


@lru_cache(maxsize=32)
def pair_table(class_name: str, derivative_tol: float = 1e-3) -> PairTable:
    """The informative pairs of ``class_name`` (cached)."""
    tpl = get_template(class_name)
    k = len(tpl.keypoint_names)
    ii, jj = np.triu_indices(k, 1)
    allp = np.stack([ii, jj], axis=1)
    x0 = np.array([tpl.default_params()[n] for n in tpl.param_names])
    d0 = _pair_distances(tpl, x0, allp)
    J = np.zeros((len(allp), len(x0)))
    for q in range(len(x0)):
        x = x0.copy()
        x[q] += 1e-4
        J[:, q] = (_pair_distances(tpl, x, allp) - d0) / 1e-4
    keep = np.abs(J).max(axis=1) > derivative_tol
    return PairTable(pairs=allp[keep], jacobian=J[keep])


def _robust_gauss_newton(res, jac, x, lo, hi, f, max_iter=15, tol=1e-8):
    """Minimise sum soft_l1(res(x)^2) (scale f) within [lo, hi]: damped Gauss-Newton on
    iteratively reweighted residuals, steps clipped to the box and accepted only when
    the robust cost decreases (a few parameters: far less overhead than least_squares).
    Returns (x, converged); IRLS can crawl where residuals sit deep in the robust tail."""

    def cost(r):
        return float(np.sum(np.sqrt(1.0 + (r / f) ** 2) - 1.0))

    r = res(x)
    c = cost(r)
    lam = 1e-6
    for _ in range(max_iter):
        J = jac(x)
        w = 1.0 / np.sqrt(1.0 + (r / f) ** 2)  # IRLS weights of soft-L1
        A = J.T @ (w[:, None] * J)
        b = J.T @ (w * r)
        improved = False
        while lam < 1e6:
            step = np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), -b)
            xn = np.clip(x + step, lo, hi)
            rn = res(xn)
            cn = cost(rn)
            if cn <= c:
                improved = True
                break
            lam *= 10.0
        if not improved:
            return x, True
        done = np.max(np.abs(xn - x)) < tol * (1.0 + np.max(np.abs(x))) or c - cn <= tol * c
        x, r, c, lam = xn, rn, cn, max(lam / 10.0, 1e-9)
        if done:
            return x, True
    return x, False


def size_from_keypoints(
    class_name: str,
    points: np.ndarray,
    valid: np.ndarray,
    weight: np.ndarray,
    init: dict[str, float] | None = None,
    cfg: SizeConfig = SizeConfig(),
) -> tuple[dict[str, float], np.ndarray]:
    """Parameters from lifted keypoint distances.

    points (k, 3) any frame (distances only), valid (k,) bool, weight (k,).
    Returns (params clipped to the catalog ranges, (P,) bool measured) in the
    template's parameter order; unmeasured parameters keep ``init`` (default:
    mid-range).
    """
    tpl = get_template(class_name)
    table = pair_table(tpl.name, cfg.derivative_tol)
    init = dict(init or tpl.default_params())
    x0 = np.array([init[n] for n in tpl.param_names], np.float64)
    use = valid[table.pairs[:, 0]] & valid[table.pairs[:, 1]]
    measured = np.abs(table.jacobian[use]).sum(axis=0) >= cfg.min_sensitivity
    if not measured.any():
        return _clip(tpl, x0), measured
    pairs = table.pairs[use]
    d_obs = np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1)
    w = np.sqrt(weight[pairs[:, 0]] * weight[pairs[:, 1]])
    lo, hi = np.array([tpl.param_ranges[n] for n in tpl.param_names]).T
    free = np.flatnonzero(measured)

    basis = keypoint_basis(tpl.name)
    if basis is not None:  # affine keypoints: pair vectors D0 + x @ DS, analytic Jacobian
        off, S = basis
        D0 = off[pairs[:, 0]] - off[pairs[:, 1]]
        DS = S[:, pairs[:, 0]] - S[:, pairs[:, 1]]
        DSf = DS[free]

        def vec(xf):
            x = x0.copy()
            x[free] = xf
            return D0 + np.tensordot(x, DS, axes=1)

        def res(xf):
            return w * (np.sqrt(np.sum(vec(xf) ** 2, axis=1)) - d_obs)

        def jac(xf):
            v = vec(xf)
            d = np.maximum(np.sqrt(np.sum(v**2, axis=1)), 1e-12)
            return (w / d)[:, None] * np.einsum("mk,qmk->mq", v, DSf)
    else:
        def res(xf):
            x = x0.copy()
            x[free] = xf
            return w * (_pair_distances(tpl, x, pairs) - d_obs)

    xs = np.clip(x0[free], lo[free], hi[free])
    converged = False
    if basis is not None:
        xs, converged = _robust_gauss_newton(res, jac, xs, lo[free], hi[free], cfg.loss_scale_m)
    else:
        jac = "2-point"
    xf = xs if converged else least_squares(
        res, xs, jac=jac, bounds=(lo[free], hi[free]), loss="soft_l1",
        f_scale=cfg.loss_scale_m, max_nfev=50).x
    x = x0.copy()
    x[free] = xf
    return _clip(tpl, x), measured


RIM_QUANTILE = 0.98
"""The quantile of the dish points' distance from the boresight that measures its rim."""
CLOUD_PARAMS: dict[str, tuple[str, ...]] = {"antenna_dish": ("D",)}
"""Parameters measured on the refined cloud rather than from keypoint pairs."""


def cloud_param_mask(class_name: str) -> np.ndarray:
    """(P,) bool: the parameters ``size_from_cloud`` measures, template order."""
    tpl = get_template(class_name)
    return np.array([n in CLOUD_PARAMS.get(tpl.name, ()) for n in tpl.param_names])


def size_from_cloud(
    class_name: str,
    params: dict[str, float],
    points_obj: np.ndarray,
) -> dict[str, float]:
    """Parameters that keypoints cannot measure (``CLOUD_PARAMS``), from (N, 3)
    refined points in the object frame at the current pose.  Today: antenna_dish
    D = twice the rim radius: the 98th percentile of the dish points' distance rho
    from the boresight over sqrt(0.98), as points spread evenly over a disk or cone
    of radius R (pixels on its surface) have their q-quantile of rho at R sqrt(q)
    (without the division: D 0.3-0.9 % short in whole views of the map recordings'
    dishes, docs/fitting.md section 3)."""
    tpl = get_template(class_name)
    out = dict(params)
    if tpl.name == "antenna_dish" and len(points_obj) >= 10:
        D = params["D"]
        rho = np.linalg.norm(points_obj[:, :2], axis=1)
        on_dish = (points_obj[:, 2] > -0.02) & (points_obj[:, 2] < 0.15 * D + 0.05) & (rho > 0.05)
        if on_dish.sum() >= 10:
            lo, hi = tpl.param_ranges["D"]
            q = RIM_QUANTILE
            out["D"] = float(np.clip(2 * np.quantile(rho[on_dish], q) / np.sqrt(q), lo, hi))
    return out
