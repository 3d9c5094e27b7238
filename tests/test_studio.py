"""The rendered library's room (humanoid_pose.images.sources.studio), on its own.

Known answers: the geometry the module documents (a square room 80 m across, walls
60 m high at its edges, a floor plane at z = 0, two directional lights), none of it
colliding with the body, and a model's own floor and lights gone before it is added.
"""

from __future__ import annotations

import mujoco
import numpy as np

from humanoid_pose.images.sources import studio
from humanoid_pose.robot.model import model_path


def _spec() -> mujoco.MjSpec:
    return mujoco.MjSpec.from_file(str(model_path("humanoid", scene=True)))


def test_strip_scene_removes_the_model_s_floor_and_lights():
    spec = _spec()
    before = spec.compile()
    # The shipped scene has its own floor plane and two lights.
    assert (before.geom_type == mujoco.mjtGeom.mjGEOM_PLANE).sum() == 1 and before.nlight == 2
    studio.strip_scene(spec)
    after = spec.compile()
    assert not (after.geom_type == mujoco.mjtGeom.mjGEOM_PLANE).any() and after.nlight == 0
    assert after.nbody == before.nbody  # The body itself untouched.


def test_add_studio_builds_the_documented_room():
    spec = _spec()
    studio.strip_scene(spec)
    n_floors, n_walls = studio.add_studio(spec, 1280, 960)
    m = spec.compile()
    assert n_floors >= 2 and n_walls >= 2
    for name in studio.floor_materials(n_floors) + studio.wall_materials(n_walls):
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MATERIAL, name) >= 0, name
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, studio.FLOOR_GEOM)
    assert m.geom_type[floor] == mujoco.mjtGeom.mjGEOM_PLANE
    np.testing.assert_allclose(m.geom_pos[floor], 0.0)
    np.testing.assert_allclose(m.geom_size[floor][:2], studio.ROOM_HALF)
    centres = []
    for name in studio.WALL_GEOMS:
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
        centres.append(m.geom_pos[g])
        # 60 m high, standing on the floor.
        np.testing.assert_allclose(m.geom_pos[g][2], m.geom_size[g][2], atol=1e-9)
        np.testing.assert_allclose(2 * m.geom_size[g][2], 60.0)
    # One wall at each edge of the square room.
    edges = sorted(tuple(np.round(c[:2], 6)) for c in centres)
    r = studio.ROOM_HALF
    assert edges == sorted([(r, 0.0), (-r, 0.0), (0.0, r), (0.0, -r)])
    room = [floor] + [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in studio.WALL_GEOMS]
    assert (m.geom_contype[room] == 0).all() and (m.geom_conaffinity[room] == 0).all()
    assert (m.geom_group[room] == studio.STUDIO_GROUP).all()
    lights = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_LIGHT, n) for n in studio.LIGHTS]
    assert min(lights) >= 0 and m.nlight == len(studio.LIGHTS)
    # The off-screen buffer fits the largest image asked for.
    assert m.vis.global_.offwidth >= 1280 and m.vis.global_.offheight >= 960
