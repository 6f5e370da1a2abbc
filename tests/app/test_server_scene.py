"""MuJoCo model -> viser scene: static once, one node per moving body, atomic pose batches."""
import contextlib

import mujoco
import numpy as np
import pytest
import viser

from app.input import screen_mapping
from app.scene import MujocoScene, geom_mesh, look_camera, moving_bodies

MJCF = """
<mujoco>
  <asset>
    <mesh name="tet" vertex="0 0 0  0.1 0 0  0 0.1 0  0 0 0.1"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1" rgba="0.9 0.9 0.9 1"/>
    <body name="table" pos="0.5 0 0.3">
      <geom type="box" size="0.3 0.4 0.02" rgba="0.6 0.4 0.2 1"/>
    </body>
    <body name="link1" pos="0 0 0.1">
      <joint name="j1" type="hinge" axis="0 0 1"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.04" rgba="0.2 0.2 0.2 1"/>
      <body name="link2" pos="0 0 0.3">
        <joint name="j2" type="hinge" axis="0 1 0"/>
        <geom type="cylinder" fromto="0 0 0 0.3 0 0" size="0.03"/>
        <geom type="mesh" mesh="tet" pos="0.3 0 0"/>
        <geom type="sphere" size="0.02" group="3"/>
      </body>
    </body>
    <body name="target" mocap="true" pos="0.4 0 0.5">
      <geom type="ellipsoid" size="0.02 0.03 0.01" rgba="1 0 0 0.5" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def server():
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


@pytest.fixture()
def model_data():
    m = mujoco.MjModel.from_xml_string(MJCF)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, d


def test_geom_meshes_have_the_right_size(model_data):
    m, _ = model_data
    box = geom_mesh(m, 1)
    np.testing.assert_allclose(box.extents, [0.6, 0.8, 0.04], atol=1e-9)
    capsule = geom_mesh(m, 2)
    np.testing.assert_allclose(capsule.extents, [0.08, 0.08, 0.38], atol=1e-3)
    assert geom_mesh(m, 4).vertices.shape == (4, 3)


def test_static_bodies_once_and_one_node_per_moving_body(server, model_data):
    m, d = model_data
    assert [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in moving_bodies(m)] == \
        ["link1", "link2", "target"]
    scene = MujocoScene(server, m, d, root="/t1")
    assert scene.n_static == 2            # floor + table
    assert scene.n_moving_geoms == 4      # capsule, cylinder, mesh, ellipsoid; group 3 hidden
    assert len(scene._handles) == 3


def test_poses_follow_physics_in_one_atomic_batch(server, model_data, monkeypatch):
    m, d = model_data
    scene = MujocoScene(server, m, d, root="/t2")
    entered = []
    real = server.atomic

    @contextlib.contextmanager
    def counting():
        entered.append(1)
        with real():
            yield

    monkeypatch.setattr(server, "atomic", counting)
    assert scene.push(scene.snapshot(d)) == 0     # nothing moved since creation: nothing sent
    d.qpos[:] = [0.7, -0.4]
    mujoco.mj_forward(m, d)
    n = scene.push(scene.snapshot(d))
    assert n == 2 and len(entered) == 1          # link1 + link2 moved, mocap did not
    link2 = m.body("link2").id
    h = scene._handles[link2]
    np.testing.assert_allclose(h.position, d.xpos[link2], atol=1e-6)
    np.testing.assert_allclose(h.wxyz, d.xquat[link2], atol=1e-6)


def test_camera_makes_stick_up_move_away_on_screen():
    e = np.array([[1.0, 0, 0], [0, 1.0, 0]])      # a table plane
    pos, look, world_up, right, up = look_camera([0.5, 0, 0.3], e)
    assert pos[2] > 0.3 and pos[1] < 0                # above the table, in front of it
    m = screen_mapping(e, right, up)
    away = m @ [0, 1]
    # 'away' = along the viewing direction projected on the plane
    fwd = (look - pos)[:2] / np.linalg.norm((look - pos)[:2])
    assert away @ fwd > 0.99
