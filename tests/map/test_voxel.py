"""The occupancy voxel map: free space before a surface, occupied at it, unknown behind."""

from __future__ import annotations

import numpy as np
import pytest
import synthetic as S

from orbitsight.map.voxel import VoxelConfig, VoxelMap, pack_keys, unpack_keys

R = S.rays()


def _wall_map(T_world_cam=None, no_hit=None, cfg=None):
    depth, _ = S.depth_frame(S.plane_hits(R, [0, 0, -1], [0, 0, 2.0]))
    vm = VoxelMap(cfg or VoxelConfig(pixel_step=4))
    n = vm.integrate(depth.points_cam, np.eye(4) if T_world_cam is None else T_world_cam, no_hit)
    return vm, n


def test_free_before_the_wall_occupied_at_it_unknown_behind():
    vm, n = _wall_map()
    assert n == (S.W // 4) * (S.H // 4)
    ray = R[62, 82] / R[62, 82, 2]  # a pixel the map casts a ray through
    axis = np.array([ray * z for z in (0.5, 1.0, 1.9, 2.0, 2.5)])
    vm.integrate(S.depth_frame(S.plane_hits(R, [0, 0, -1], [0, 0, 2.0]))[0].points_cam,
                 np.eye(4))  # a second look: two misses make a voxel free
    assert vm.is_free(axis).tolist() == [True, True, True, False, False]
    assert vm.is_occupied(axis).tolist() == [False, False, False, True, False]
    assert np.isnan(vm.log_odds_at(axis[4:]))[0]  # behind the wall: never observed
    occ = vm.occupied_points()
    assert len(occ) > 100 and np.all(np.abs(occ[:, 2] - 2.0) < 0.03)


def test_camera_pose_places_the_map_in_the_world():
    T = S.pose([1.0, 0.0, 0.0], [0, np.pi / 2, 0])  # camera looks along world +x
    vm, _ = _wall_map(T)
    occ = vm.occupied_points()
    assert np.all(np.abs(occ[:, 0] - 3.0) < 0.03)


def test_target_pixels_carve_but_do_not_occupy():
    no_hit = np.zeros((S.H, S.W), bool)
    no_hit[40:80, 60:100] = True
    vm, _ = _wall_map(no_hit=no_hit)
    centre = np.array([[0.0, 0.0, 2.0]])
    assert not vm.is_occupied(centre)[0]
    assert vm.log_odds_at([[0.0, 0.0, 1.0]])[0] < 0  # the ray to it was carved


def test_keys_round_trip_and_range():
    ijk = np.array([[0, 0, 0], [-5, 7, 123], [2**20 - 1, -(2**20), 3]])
    assert np.array_equal(unpack_keys(pack_keys(ijk)), ijk)
    with pytest.raises(ValueError, match="out of the map's range"):
        pack_keys(np.array([[2**20, 0, 0]]))


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="voxel_m must be > 0"):
        VoxelMap(VoxelConfig(voxel_m=0))
    vm = VoxelMap()
    with pytest.raises(ValueError, match=r"points_cam must be \(H, W, 3\)"):
        vm.integrate(np.zeros((4, 4)), np.eye(4))
    with pytest.raises(ValueError, match=r"T_world_cam must be \(4, 4\)"):
        vm.integrate(np.zeros((4, 4, 3)), np.eye(3))
    assert vm.is_free(np.zeros((2, 3))).tolist() == [False, False]  # nothing observed yet


def test_a_placed_target_only_carves_one_stage_4_skipped_occupies_its_voxels():
    from orbitsight.map.builder import MapBuilder, MapConfig

    left, right = [-0.45, 0.0, 1.5], [0.45, 0.0, 1.5]
    depth, idx = S.depth_frame(S.plane_hits(R, [0, 0, -1], [0, 0, 2.5]),
                               S.sphere_hits(R, left, 0.25), S.sphere_hits(R, right, 0.25))
    builder = MapBuilder(S.K, S.DIST, MapConfig(find_obstacles=False,
                                                voxel=VoxelConfig(pixel_step=2)))
    placed = S.estimate("fuel_tank", S.pose(left), detection=0)  # detection 1 was skipped
    for f in range(2):
        builder.update(f, np.eye(4), depth, [idx == 1, idx == 2], [1.0, 1.0], [placed])
    occ = builder.scene().free_space.occupied_points()
    on_left = np.abs(np.linalg.norm(occ - left, axis=1) - 0.25) < 0.05
    on_right = np.abs(np.linalg.norm(occ - right, axis=1) - 0.25) < 0.05
    assert not on_left.any()  # its model stands for it
    assert on_right.sum() > 20  # nothing else in the map does
    assert (np.abs(occ[:, 2] - 2.5) < 0.03).sum() > 100  # the wall behind
