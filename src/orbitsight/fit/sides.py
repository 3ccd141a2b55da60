"""The sides of a target seen in part: which parameter each side bounds, and how the
map moves a target whose parameter changes with its seen sides kept in place.

A target cut by the image border or hidden in part (a solar panel, ``fit.plate``; a
handrail, ``fit.bar``; a fuel tank seen from one end, ``FitConfig.open_ends``) is
measured where its own edge is seen.  Along an axis where
one side is not seen (*open*), the extent seen is a lower bound of the parameter
measured along that axis.  ``ObjectEstimate.extra['open_sides']`` names the open
sides as '-x', '+x', '-y', '+y' (a tank's ends '-z', '+z') in the target's frame.
"""

from __future__ import annotations

import numpy as np

SIDE_PARAMS: dict[str, dict[str, str]] = {
    "oru_box": {"x": "L", "y": "W", "z": "H"},
    "solar_panel": {"x": "L", "y": "W"},
    "handrail": {"x": "A"},
    "fuel_tank": {"z": "C"},
}
"""Per class, the parameter measured between the two sides of each axis: a panel's
length and width; a handrail's distance between its standoffs, which its bar
overhangs by the same amount at both ends; a fuel tank's cylinder length, between its
two domes (seen from one end, ``FitConfig.open_ends``); an ORU box's three sizes, none
of them ever open, whose side seen the map keeps when a fit left one of them unmeasured
(``extra['guessed_sides']``, ``fit.evidence``)."""


def lower_bounds(class_name: str, open_sides) -> frozenset[str]:
    """Parameters that ``open_sides`` (``extra['open_sides']``) leave a lower bound."""
    params = SIDE_PARAMS.get(class_name, {})
    return frozenset(params[s[1]] for s in open_sides if s[1] in params)


def keep_seen_sides(class_name: str, T_obj: np.ndarray, params: dict[str, float],
                    new: dict[str, float], open_sides, grow_only: bool = False) -> np.ndarray:
    """(4, 4) ``T_obj`` (target to any frame) with its sides' parameters changed from
    ``params`` to ``new`` and the sides seen kept where they were: along an axis with
    one open side the origin moves towards it by half the change; with both open (or
    none) it stays.  ``grow_only``: a change that would shrink the target from its
    open side (``new`` below the extent seen) leaves the origin where it is."""
    T = np.array(T_obj, np.float64, copy=True)
    for axis, name in SIDE_PARAMS.get(class_name, {}).items():
        j = "xyz".index(axis)
        lo, hi = f"-{axis}" in open_sides, f"+{axis}" in open_sides
        change = new[name] - params[name]
        if lo != hi and not (grow_only and change < 0):
            T[:3, 3] += T[:3, j] * (1.0 if hi else -1.0) * 0.5 * change
    return T


def turned_axes(turn: np.ndarray) -> dict[str, tuple[str, float]]:
    """For a frame T turned to T @ ``turn`` ((3, 3) rotation): each new axis letter that
    lies along an old axis -> (that old axis, +1 or -1).  A roll about z by other than a
    quarter turn (a fuel tank's, ``map.types.UNDECIDED_TURNS``) carries only z."""
    out = {}
    for i, axis in enumerate("xyz"):
        j = int(np.argmax(np.abs(turn[:, i])))
        if abs(turn[j, i]) > 1.0 - 1e-6:
            out[axis] = ("xyz"[j], float(np.sign(turn[j, i])))
    return out


def turn_sides(turn: np.ndarray, sides) -> frozenset[str]:
    """The names ('-x', '+y', ...) of ``sides`` of a frame T in the frame T @ ``turn``;
    a side on an axis the turn carries onto no axis has no name there: an error."""
    new_of = {old: (new, sign) for new, (old, sign) in turned_axes(turn).items()}
    out = set()
    for side in sides:
        if side[1] not in new_of:
            raise ValueError(f"side {side!r}: the turn carries its axis onto no axis")
        new, sign = new_of[side[1]]
        out.add((side[0] if sign > 0 else {"+": "-", "-": "+"}[side[0]]) + new)
    return frozenset(out)


def turn_param_names(class_name: str, turn: np.ndarray) -> dict[str, str]:
    """The parameters of ``class_name`` measured along an axis (``SIDE_PARAMS``), each to
    the one measured along the axis ``turn`` carries it to (a solar panel's quarter turn
    about z: L to W and W to L); the others are left out."""
    params = SIDE_PARAMS.get(class_name, {})
    return {params[old]: params[new] for new, (old, _) in turned_axes(turn).items()
            if new in params and old in params}
