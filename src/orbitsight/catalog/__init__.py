"""The replacing models: template files, primitives, meshes, keypoints, signed distance.

    from orbitsight.catalog import get_template
    tpl = get_template("oru_box")            # or get_template(1)
    model = tpl.instantiate(tpl.default_params(), lod=2)
    model.keypoints                          # (11, 3) object frame, catalog order
    model.mesh()                             # watertight union of the parts
"""

from orbitsight.catalog.contract import CLASS_NAMES, KEYPOINT_FUNCTIONS, MATERIALS
from orbitsight.catalog.loader import get_template, load_catalog, load_template, parse_template
from orbitsight.catalog.model import Model, Part
from orbitsight.catalog.primitives import Box, Cone, Cylinder, Primitive, Sphere
from orbitsight.catalog.template import Mount, Symmetry, Template

__all__ = [
    "CLASS_NAMES", "KEYPOINT_FUNCTIONS", "MATERIALS",
    "get_template", "load_catalog", "load_template", "parse_template",
    "Template", "Model", "Part", "Symmetry", "Mount",
    "Box", "Cylinder", "Sphere", "Cone", "Primitive",
]
