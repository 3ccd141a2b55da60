"""Ray-cast rendering: exact stereo geometry, masks, keypoints and their visibility."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from orbitsight.camera import invert_transform, pixel_rays, project, transform_points
from orbitsight.io.rig import default_rig
from orbitsight.synth.render import render_frame
from orbitsight.synth.scene import Scene, SceneObject

catalog = pytest.importorskip("orbitsight.catalog")

RIG = default_rig()  # rectified, 0.12 m baseline, 640x480
F = RIG.K_left[0, 0]
CX, CY = RIG.K_left[0, 2], RIG.K_left[1, 2]
PARAMS = {"L": 0.4, "W": 0.3, "H": 0.2}
Z_BOX = 1.5


def _plane(z0: float, slope: float, x_range=(-1.5, 0.3)) -> trimesh.Trimesh:
    """A quad z = z0 + slope * x over x_range, y in [-1, 1] (camera = world frame)."""
    (a, b), ys = x_range, (-1.0, 1.0)
    v = np.array([[x, y, z0 + slope * x] for x in (a, b) for y in ys])
    return trimesh.Trimesh(v, [[0, 1, 3], [0, 3, 2]], process=False)


def _box_scene(T_cam_obj: np.ndarray, background: str = "space") -> Scene:
    obj = SceneObject.target(1, "oru_box", PARAMS, T_cam_obj, lod=0)
    return Scene.from_objects([obj], np.eye(4), background=background, effects=None)


def _fronto(x: float = 0.0) -> np.ndarray:
    T = np.diag([1.0, -1.0, -1.0, 1.0])  # object +z towards the camera
    T[:3, 3] = (x, 0.0, Z_BOX)
    return T


def _interp_inv_depth(depth: np.ndarray, u: np.ndarray, v: np.ndarray):
    """Linear interpolation of 1/Z along rows (exact on planes); NaN where a neighbour misses."""
    u0 = np.floor(u).astype(int)
    ok = (u0 >= 0) & (u0 + 1 < depth.shape[1])
    u0 = np.clip(u0, 0, depth.shape[1] - 2)
    a, b = depth[v, u0], depth[v, u0 + 1]
    ok &= (a > 0) & (b > 0)
    w = u - u0
    inv = (1 - w) / np.where(a > 0, a, 1) + w / np.where(b > 0, b, 1)
    return np.where(ok, inv, np.nan)


def test_stereo_geometry_is_exact():
    flat = SceneObject.from_mesh(101, "obstacle", "debris", _plane(1.5, 0.0, (0.05, 1.5)),
                                 np.eye(4))
    tilted = SceneObject.from_mesh(102, "obstacle", "debris", _plane(1.2, 0.35), np.eye(4))
    scene = Scene.from_objects([flat, tilted], np.eye(4), effects=None)
    fr = render_frame(scene, RIG, 0)
    rays = pixel_rays(RIG.K_left, RIG.dist_left, RIG.image_size)
    v, u = np.nonzero(fr.depth_left > 0)
    assert len(v) > 100_000
    Z = fr.depth_left[v, u].astype(np.float64)
    p_left = rays[v, u] * (Z / rays[v, u, 2])[:, None]
    uv_l = project(RIG.K_left, RIG.dist_left, p_left)
    p_right = transform_points(RIG.T_right_left, p_left)
    uv_r = project(RIG.K_right, RIG.dist_right, p_right)
    np.testing.assert_allclose(uv_l, np.stack([u, v], 1), atol=1e-4)
    disparity = uv_l[:, 0] - uv_r[:, 0]
    assert np.max(np.abs(disparity - F * RIG.baseline / Z)) < 0.01
    assert np.max(np.abs(uv_l[:, 1] - uv_r[:, 1])) < 1e-9
    # The fronto-parallel part lies exactly at its depth in both views.
    for depth, inst in ((fr.depth_left, fr.instances_left), (fr.depth_right, fr.instances_right)):
        np.testing.assert_allclose(depth[inst == 101], 1.5, rtol=2e-6)
    # Left points seen in the right view at the right view's own depth (1/Z is affine on planes).
    inv_r = _interp_inv_depth(fr.depth_right, uv_r[:, 0], v)
    same = ~np.isnan(inv_r) & _same_surface(fr.instances_right, uv_r[:, 0], v,
                                            fr.instances_left[v, u])
    assert same.sum() > 0.8 * len(v)  # the rest leave the right image or are occluded there
    np.testing.assert_allclose(1 / inv_r[same], p_right[same, 2], rtol=1e-5)
    # And the right view's hits project back into the left view consistently.
    vr, ur = np.nonzero(fr.depth_right > 0)
    Zr = fr.depth_right[vr, ur].astype(np.float64)
    q_right = rays[vr, ur] * (Zr / rays[vr, ur, 2])[:, None]
    q_left = transform_points(invert_transform(RIG.T_right_left), q_right)
    uv = project(RIG.K_left, RIG.dist_left, q_left)
    inv_l = _interp_inv_depth(fr.depth_left, uv[:, 0], vr)
    ok = ~np.isnan(inv_l) & _same_surface(fr.instances_left, uv[:, 0], vr,
                                          fr.instances_right[vr, ur])
    assert ok.sum() > 0.8 * len(vr)
    np.testing.assert_allclose(1 / inv_l[ok], q_left[ok, 2], rtol=1e-5)


def _same_surface(inst: np.ndarray, u: np.ndarray, v: np.ndarray, ids: np.ndarray):
    """Both row neighbours of the fractional column u carry instance ``ids``."""
    u0 = np.clip(np.floor(u).astype(int), 0, inst.shape[1] - 2)
    return (inst[v, u0] == ids) & (inst[v, u0 + 1] == ids)


def test_known_box_mask_bbox_and_visibility():
    fr = render_frame(_box_scene(_fronto()), RIG, 0)
    w, h = RIG.image_size
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    z_front = Z_BOX - PARAMS["H"] / 2
    # Pixel centres strictly inside the projected front face (its edges, in pixels).
    du = np.abs(u - CX) - F * PARAMS["L"] / 2 / z_front
    dv = np.abs(v - CY) - F * PARAMS["W"] / 2 / z_front
    margin = np.maximum(du, dv)  # < 0 inside, > 0 outside
    assert np.min(np.abs(margin)) > 0.05  # no pixel centre near an edge: the mask is exact
    np.testing.assert_array_equal(fr.instances_left == 1, margin < 0)
    ys, xs = np.nonzero(fr.instances_left == 1)
    x0, x1 = np.ceil(CX - F * 0.2 / z_front), np.floor(CX + F * 0.2 / z_front)
    y0, y1 = np.ceil(CY - F * 0.15 / z_front), np.floor(CY + F * 0.15 / z_front)
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (x0, x1, y0, y1)
    np.testing.assert_allclose(fr.depth_left[fr.instances_left == 1], z_front, rtol=2e-6)
    assert np.all(fr.depth_left[fr.instances_left == 0] == 0)
    (t,) = fr.targets
    names = list(t.keypoint_names)
    front = [names.index(n) for n in ("c001", "c101", "c011", "c111")]
    back = [names.index(n) for n in ("c000", "c100", "c010", "c110")]
    assert np.all(t.keypoints_visibility[front] == 2)
    assert np.all(t.keypoints_visibility[back] == 1)


def test_keypoints_outside_the_image_get_zero():
    fr = render_frame(_box_scene(_fronto(x=0.9)), RIG, 0)
    (t,) = fr.targets
    w, h = RIG.image_size
    uv = t.keypoints_image
    outside = (uv[:, 0] >= w - 0.5) | (uv[:, 0] < -0.5) | (uv[:, 1] >= h - 0.5) | (uv[:, 1] < -0.5)
    assert 0 < outside.sum() < len(uv)
    np.testing.assert_array_equal(t.keypoints_visibility == 0, outside)
    assert np.all(t.keypoints_visibility[~outside] > 0)


@pytest.mark.parametrize("dist", [None, (-0.25, 0.08, 0.001, -0.001, 0.0)])
def test_keypoints_land_where_template_and_pose_say(dist):
    rig = default_rig(dist=dist)
    T_wc = np.eye(4)
    T_wc[:3, 3] = (0.05, -0.02, 0.1)
    R = trimesh.transformations.euler_matrix(0.5, -0.4, 0.3)[:3, :3]
    T_wo = np.eye(4)
    T_wo[:3, :3], T_wo[:3, 3] = R, (0.1, 0.05, 1.6)
    obj = SceneObject.target(1, "oru_box", PARAMS, T_wo, lod=2)
    scene = Scene.from_objects([obj], T_wc, effects=None)
    fr = render_frame(scene, rig, 0)
    (t,) = fr.targets
    model = catalog.get_template("oru_box").instantiate(PARAMS, lod=2)
    T_co = invert_transform(T_wc) @ T_wo
    np.testing.assert_allclose(t.T_cam_obj, T_co, atol=1e-12)
    np.testing.assert_allclose(t.keypoints_cam, transform_points(T_co, model.keypoints), atol=1e-9)
    expected = project(rig.K_left, rig.dist_left, transform_points(T_co, model.keypoints))
    np.testing.assert_allclose(t.keypoints_image, expected, atol=1e-6)
    vis = t.keypoints_visibility == 2
    assert vis.sum() >= 4
    ij = np.rint(t.keypoints_image[vis]).astype(int)
    # Visible keypoints lie on the object's own mask (corners may sit on its rim).
    for x, y in ij:
        assert np.any(fr.instances_left[max(y - 1, 0):y + 2, max(x - 1, 0):x + 2] == 1)


def test_shading_normals_match_the_catalog():
    from orbitsight.synth.scene import analytic_normals

    for name in ("fuel_tank", "antenna_dish", "grapple_fixture"):
        tpl = catalog.get_template(name)
        params = tpl.sample_params(np.random.default_rng(3))
        obj = SceneObject.target(1, name, params, np.eye(4), lod=2)
        model = obj.model()
        mesh = obj.mesh()
        # Face centroids pushed onto nothing: compare at points well inside faces.
        pts = mesh.triangles_center.astype(np.float32)
        part = obj.face_part
        ours = analytic_normals(obj.part_shapes, part, pts, mesh.face_normals.astype(np.float32))
        ref = model.shading_normals(pts, part)
        agree = np.einsum("ij,ij->i", ours, ref) > 0.995
        assert agree.mean() > 0.97, name


def test_sky_has_zero_disparity_and_no_depth():
    T = np.eye(4)
    T[:3, :3] = trimesh.transformations.euler_matrix(0.3, 1.1, -0.2)[:3, :3]
    a = np.radians(68.0 + 5.0)  # the limb 5 degrees below the image centre
    scene = Scene.from_objects([], T, earth_dir_world=np.cos(a) * T[:3, 2] + np.sin(a) * T[:3, 1],
                               earth_visible=True, sun_dir_world=-T[:3, 2], effects=None)
    fr = render_frame(scene, RIG, 0)
    np.testing.assert_array_equal(fr.left_rgb, fr.right_rgb)  # stars and Earth at infinity
    assert np.all(fr.depth_left == 0) and np.all(fr.instances_left == 0)
    grey = fr.left_rgb.max(axis=2)
    assert (grey > 60).mean() > 0.1  # the lit Earth fills part of the view
    sky = grey[:100]  # the top rows look past the limb: black with stars
    assert np.median(sky) == 0 and np.sum(sky > 20) >= 5
    # Moving the camera without turning it leaves the sky where it was.
    T2 = T.copy()
    T2[:3, 3] += (0.3, -0.2, 0.5)
    moved = Scene.from_objects([], T2, earth_dir_world=scene.sky.earth_dir_world,
                               earth_visible=True, sun_dir_world=-T[:3, 2], effects=None)
    np.testing.assert_array_equal(render_frame(moved, RIG, 0).left_rgb, fr.left_rgb)


def _face_pixels(material: str, flip: bool = False, name="oru_box", params=PARAMS, part="body"):
    T = _fronto()
    if flip:
        T[:3, :3] = T[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    obj = SceneObject.target(1, name, params, T, lod=0, materials={part: material})
    # Sun off the camera axis: no mirror glint on the flat faces.
    scene = Scene.from_objects([obj], np.eye(4), sun_dir_world=(0.6, -0.3, -0.75), effects=None)
    fr = render_frame(scene, RIG, 0)
    return fr.left_rgb[fr.instances_left == 1].astype(float)


def test_materials_look_as_the_catalog_says():
    paint, gold = _face_pixels("white_paint"), _face_pixels("mli_gold")
    grey_paint, grey_gold = paint.mean(axis=1), gold.mean(axis=1)
    # Matte face, evenly lit: white, with only subtle wear (mottling, grime; materials.wear).
    assert grey_paint.mean() > 150 and 2 < grey_paint.std() < 12
    assert grey_gold.std() > 3 * grey_paint.std()  # crinkled foil: facets and glints
    assert gold[:, 0].mean() > gold[:, 2].mean() + 10  # gold, not grey
    sp = {"L": 0.8, "W": 0.5, "T": 0.03}
    cells = _face_pixels("white_paint", name="solar_panel", params=sp, part="panel")
    back = _face_pixels("white_paint", True, name="solar_panel", params=sp, part="panel")
    assert np.median(cells) < 40 < 150 < np.median(back)  # dark cells, white back
    assert cells[:, 2].mean() > cells[:, 0].mean()  # bluish
    assert np.percentile(cells.mean(axis=1), 99) > 60  # the light lines between cells


def test_reused_ray_scene_renders_as_a_fresh_one():
    """The per-process RaycastingScene cache is invisible: same frames, moving objects move."""
    from orbitsight.synth import render

    still = SceneObject.target(1, "oru_box", PARAMS, _fronto(-0.25), lod=0)
    moving = SceneObject.target(2, "oru_box", PARAMS, _fronto(0.25), lod=0)
    moving = dataclasses.replace(moving, velocity_world=np.array([0.5, 0.0, 0.0]))
    scene = Scene.from_objects([still, moving], np.stack([np.eye(4)] * 3), effects=None)
    warm = [render_frame(scene, RIG, f) for f in (0, 1, 2)]
    for f, fr in zip((0, 1, 2), warm, strict=True):
        render._SCENE_CACHE.clear()
        cold = render_frame(scene, RIG, f)
        np.testing.assert_array_equal(fr.depth_left, cold.depth_left)
        np.testing.assert_array_equal(fr.instances_right, cold.instances_right)
        np.testing.assert_array_equal(fr.left_rgb, cold.left_rgb)
    # The moving box's mask shifts right (0.05 m per frame at 10 fps), the still one stays.
    cols = [np.nonzero((fr.instances_left == 2).any(0))[0] for fr in warm]
    assert cols[0][0] < cols[1][0] < cols[2][0]
    still_masks = [fr.instances_left == 1 for fr in warm]
    assert np.array_equal(still_masks[0], still_masks[2])


def test_paint_wear_is_subtle_object_anchored_and_fades_with_footprint():
    """Wear on paint: albedo factors near 1, a function of the object point only
    (so both stereo views agree), and sub-pixel detail fades for large footprints."""
    from orbitsight.synth import materials as M

    rng = np.random.default_rng(0)
    n = 20000
    p = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
    nrm = rng.normal(size=(n, 3)).astype(np.float32)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    white = M.MATERIAL_INDEX["white_paint"]
    mat = np.full(n, white, np.int64)
    base = M.MATERIALS["white_paint"].diffuse[0]

    def factor(mat, p, nrm, fp):
        d, *_ = M.surface_properties(mat, p, nrm, np.full(len(mat), fp, np.float32))
        return d[:, 0] / np.float32(base)

    near, far = factor(mat, p, nrm, 0.002), factor(mat, p, nrm, 0.05)
    assert near.dtype == np.float32 and 0.4 < near.min() and near.max() < 1.35
    assert np.percentile(near, 1) > 0.75  # dark speckles and scuffs are sparse
    assert 0.02 < near.std() < 0.15 and abs(near.mean() - 1) < 0.03
    assert far.std() < 0.8 * near.std()  # finest octave and grime faded out
    # Per point, whatever else is in the batch (other materials, order).
    mixed = mat.copy()
    mixed[::2] = M.MATERIAL_INDEX["mli_gold"]
    again = factor(mixed[::-1].copy(), p[::-1].copy(), nrm[::-1].copy(), 0.002)[::-1]
    np.testing.assert_allclose(again[1::2], near[1::2], rtol=1e-6)
    gold, *_ = M.surface_properties(mixed[::2].copy(), p[::2].copy(), nrm[::2].copy(),
                                    np.full(n // 2, 0.002, np.float32))
    assert np.ptp(gold, axis=0).max() == 0  # foil albedo untouched
