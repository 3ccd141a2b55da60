"""A template's signed distance at any parameter vector without instantiating a Model.

Every catalog primitive's numbers (sizes, radii, centres; axes are constant) are
affine in the template parameters ("D/2", "0.15*D", "F + 0.03"): ``ParametricSDF``
checks that once per (class, lod), like ``fit.size.keypoint_basis``, and then a
parameter vector gives a ``catalog.primitives.PrimitiveStack`` (all primitives in
one vectorised pass, with the analytic spatial gradient) in microseconds.  A
template that is not affine falls back to ``Template.instantiate``.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from orbitsight.catalog import get_template
from orbitsight.catalog.primitives import PrimitiveStack, primitive_attributes


class ParametricSDF:
    """Signed distance (and gradient) of ``class_name`` at lod ``lod`` for any parameters."""

    def __init__(self, class_name: str, lod: int = 1):
        self.template = tpl = get_template(class_name)
        self.lod = lod
        self.names = tpl.param_names
        self.specs = [s for s in tpl.part_specs if s.lod <= lod]
        self._cache: dict[tuple, PrimitiveStack] = {}
        self.analytic_params = False
        self._basis = self._affine_basis()

    def _attrs(self, x: np.ndarray) -> list[np.ndarray] | None:
        p = dict(zip(self.names, (float(v) for v in x), strict=True))
        try:
            return [primitive_attributes(s.build(p)) for s in self.specs]
        except ValueError:
            return None

    def _affine_basis(self):
        tpl = self.template
        lo, hi = np.array([tpl.param_ranges[n] for n in self.names]).T
        x0 = 0.5 * (lo + hi)
        a0 = self._attrs(x0)
        if a0 is None:
            return None
        flat0 = np.concatenate(a0)
        S = []
        for q in range(len(x0)):
            x = x0.copy()
            x[q] += 0.01
            aq = self._attrs(x)
            if aq is None:
                return None
            S.append((np.concatenate(aq) - flat0) / 0.01)
        S = np.array(S).reshape(len(x0), -1)
        off = flat0 - x0 @ S
        for f in (0.3, 0.8):
            x1 = lo + f * (hi - lo)
            a1 = self._attrs(x1)
            if a1 is None or not np.allclose(off + x1 @ S, np.concatenate(a1), atol=1e-9):
                return None
        splits = np.cumsum([len(a) for a in a0])[:-1]
        # per part (8, P) attribute slopes, zero-padded; analytic parameter derivatives
        # need fixed axes (cylinder 2:5, cone 5:8)
        per = np.split(S, splits, axis=1)
        axis_cols = {"cylinder": slice(2, 5), "cone": slice(5, 8)}
        fixed = all(not np.any(np.abs(Sp[:, axis_cols[sp.primitive]]) > 1e-12)
                    for sp, Sp in zip(self.specs, per, strict=True) if sp.primitive in axis_cols)
        slopes = np.zeros((len(per), 8, len(x0)))
        for i, Sp in enumerate(per):
            slopes[i, : Sp.shape[1]] = Sp.T
        self.analytic_params = fixed
        self._slopes = slopes
        return off, S, splits

    def stack(self, x) -> PrimitiveStack:
        """The primitives at parameter vector x (P,) (template order, inside the ranges)."""
        x = np.asarray(x, np.float64)
        key = tuple(x.tolist())
        st = self._cache.get(key)
        if st is not None:
            return st
        p = dict(zip(self.names, key, strict=True))
        if self._basis is None:
            m = self.template.instantiate(p, lod=self.lod)
            st = PrimitiveStack.from_primitives([part.primitive for part in m.parts])
        else:
            off, S, splits = self._basis
            attrs = np.split(off + x @ S, splits)
            keep = [i for i, s in enumerate(self.specs) if s.active(p)]
            st = PrimitiveStack(tuple(self.specs[i].primitive for i in keep),
                                [attrs[i] for i in keep])
            st.param_slopes = self._slopes[keep]
        if len(self._cache) > 32:
            self._cache.clear()
        self._cache[key] = st
        return st

    def sdf_grad_params(self, x, points_obj: np.ndarray):
        """Signed distance (N,), spatial gradient (N, 3) and derivative (N, P) with respect
        to the parameters (analytic; requires ``analytic_params``)."""
        st = self.stack(x)
        s, g, dA, win = st.sdf_grad_attributes(points_obj)
        return s, g, np.einsum("na,nap->np", dA, st.param_slopes[win])

    def sdf(self, x, points_obj: np.ndarray) -> np.ndarray:
        """(N,) signed distance of (N, 3) object-frame points at parameters x."""
        return self.stack(x).sdf(points_obj)


@lru_cache(maxsize=32)
def parametric_sdf(class_name: str, lod: int = 1) -> ParametricSDF:
    """The cached ``ParametricSDF`` of a class and lod."""
    return ParametricSDF(class_name, lod)
