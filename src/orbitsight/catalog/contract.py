"""The project's copy of the outside contract (shared/spec/catalog.md).

Template files for these classes are checked against this table when loaded:
category id, parameter names and ranges (in order), keypoint names (in order) and
their functions.  Geometry formulas live only in the template files.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ClassContract:
    """What catalog.md fixes for one class."""

    category_id: int
    """COCO-style 1-based class number."""
    params: tuple[tuple[str, float, float], ...]
    """(name, min, max) per parameter, in catalog order; metres."""
    keypoints: tuple[tuple[str, str], ...]
    """(name, function) per keypoint, in catalog order."""


CONTRACT: dict[str, ClassContract] = {
    "oru_box": ClassContract(
        1,
        (("L", 0.30, 0.60), ("W", 0.20, 0.45), ("H", 0.15, 0.35)),
        tuple((f"c{i}{j}{k}", "corner") for k in (0, 1) for j in (0, 1) for i in (0, 1))
        + (("handle", "grasp"), ("connector", "connector"), ("button", "button")),
    ),
    "solar_panel": ClassContract(
        2,
        (("L", 0.60, 1.60), ("W", 0.40, 1.00), ("T", 0.02, 0.05)),
        (("f00", "corner"), ("f10", "corner"), ("f01", "corner"), ("f11", "corner"),
         ("hinge_a", "hinge"), ("hinge_b", "hinge")),
    ),
    "fuel_tank": ClassContract(
        3,
        (("R", 0.12, 0.30), ("C", 0.00, 0.60)),
        (("valve", "valve"), ("bottom", "apex"), ("lug_a", "mount"), ("lug_b", "mount"),
         ("feed_port", "connector")),
    ),
    "grapple_fixture": ClassContract(
        4,
        (("B", 0.20, 0.35), ("S", 0.15, 0.30)),
        (("p00", "corner"), ("p10", "corner"), ("p01", "corner"), ("p11", "corner"),
         ("knob", "grasp"), ("cam_tip", "cam")),
    ),
    "antenna_dish": ClassContract(
        5,
        (("D", 0.40, 1.00), ("F", 0.25, 0.60)),
        (("rim_center", "center"), ("feed_tip", "feed"), ("mount_base", "mount")),
    ),
    "handrail": ClassContract(
        6,
        (("A", 0.30, 0.90), ("S", 0.05, 0.10)),
        (("foot_a", "mount"), ("foot_b", "mount"), ("end_a", "corner"), ("end_b", "corner"),
         ("grip", "grasp")),
    ),
}
"""Class name -> contract, in category-id order."""

CLASS_NAMES: tuple[str, ...] = tuple(CONTRACT)
"""The six catalog classes; CLASS_NAMES[category_id - 1] is the class name."""

KEYPOINT_FUNCTIONS: tuple[str, ...] = (
    "corner", "grasp", "connector", "button", "valve", "mount", "hinge", "cam", "feed",
    "center", "apex",
)
"""Keypoint functions named by the catalog."""

MATERIALS: tuple[str, ...] = (
    "white_paint", "light_grey_paint", "grey_paint", "dark_grey_paint", "beige_paint",
    "yellow_paint", "orange_paint", "red_paint", "green_paint", "mli_gold", "mli_silver",
    "solar_cells", "bright_metal", "grey_metal", "marker_bw",
)
"""Material names a template may use; the renderer maps each to an appearance."""

LODS: tuple[int, ...] = (0, 1, 2)
"""Levels of detail: 0 bounding body, 1 major parts, 2 small functional details."""
