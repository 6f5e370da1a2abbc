"""Draw any MuJoCo model in a viser scene and keep it in step with the physics.

`MujocoScene` converts every visible geom once: geoms of static bodies (welded
to the world) are added at their world pose and never touched again; each
moving body gets one frame node with its geoms as children, so a frame costs
one position + orientation per moving body, sent inside `server.atomic()` so
the browser applies a whole arm pose at once. The task overlays (path, start
and goal markers, cursor, inferred constraint, raw-input ghost) live here too.
"""
from __future__ import annotations

import mujoco
import numpy as np
import trimesh
import viser

G = mujoco.mjtGeom
VISIBLE_GROUPS = (0, 1, 2)   # what MuJoCo's own viewer shows by default


def _rgb(rgba) -> tuple[int, int, int]:
    return tuple(int(round(255 * float(c))) for c in rgba[:3])


def geom_rgba(model: mujoco.MjModel, g: int) -> np.ndarray:
    mat = model.geom_matid[g]
    if mat >= 0 and np.allclose(model.geom_rgba[g], [0.5, 0.5, 0.5, 1.0]):
        return model.mat_rgba[mat]   # MuJoCo uses the material colour unless geom rgba is set
    return model.geom_rgba[g]


def geom_mesh(model: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    """Triangle mesh of one geom in its own frame, or None for types not drawn."""
    t, size = model.geom_type[g], model.geom_size[g]
    if t == G.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * size)
    if t == G.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    if t == G.mjGEOM_ELLIPSOID:
        m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        m.apply_scale(size)
        return m
    if t == G.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[16, 8])
    if t == G.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=24)
    if t == G.mjGEOM_PLANE:
        sx, sy = (size[0] or 1.0), (size[1] or 1.0)   # 0 means infinite: draw 2 m
        return trimesh.creation.box(extents=(2 * sx, 2 * sy, 0.002))
    if t == G.mjGEOM_MESH:
        mid = model.geom_dataid[g]
        v0, nv = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        f0, nf = model.mesh_faceadr[mid], model.mesh_facenum[mid]
        return trimesh.Trimesh(model.mesh_vert[v0:v0 + nv].copy(),
                               model.mesh_face[f0:f0 + nf].copy(), process=False)
    return None   # height fields, SDFs: not used by this app


def _mat_to_wxyz(xmat) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(xmat, dtype=float).ravel())
    return q


def moving_bodies(model: mujoco.MjModel) -> list[int]:
    """Bodies that can move: not welded to the world, or mocap."""
    return [b for b in range(1, model.nbody)
            if model.body_weldid[b] != 0 or model.body_mocapid[b] >= 0]


class MujocoScene:
    """The arm and its world, mirrored into `server.scene` under `root`."""

    def __init__(self, server: viser.ViserServer, model: mujoco.MjModel, data: mujoco.MjData,
                 root: str = "/world", groups=VISIBLE_GROUPS):
        self.server, self.model, self.root = server, model, root
        self.bodies = moving_bodies(model)
        self._handles: dict[int, viser.FrameHandle] = {}
        self._last: dict[int, np.ndarray] = {}
        self.n_static = self.n_moving_geoms = 0
        moving = set(self.bodies)
        for b in self.bodies:
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}"
            self._handles[b] = server.scene.add_frame(
                f"{root}/b{b}_{name}", show_axes=False,
                position=data.xpos[b].copy(), wxyz=data.xquat[b].copy())
            self._last[b] = np.concatenate([data.xpos[b], data.xquat[b]])
        for g in range(model.ngeom):
            rgba = geom_rgba(model, g)
            if model.geom_group[g] not in groups or rgba[3] <= 0.01:
                continue
            mesh = geom_mesh(model, g)
            if mesh is None:
                continue
            b = model.geom_bodyid[g]
            kw = dict(color=_rgb(rgba), opacity=None if rgba[3] >= 0.99 else float(rgba[3]),
                      flat_shading=model.geom_type[g] == G.mjGEOM_BOX)
            if b in moving:
                parent = self._handles[b].name
                server.scene.add_mesh_simple(f"{parent}/g{g}", mesh.vertices, mesh.faces,
                                             position=model.geom_pos[g].copy(),
                                             wxyz=model.geom_quat[g].copy(), **kw)
                self.n_moving_geoms += 1
            else:
                server.scene.add_mesh_simple(f"{root}/static/g{g}", mesh.vertices, mesh.faces,
                                             position=data.geom_xpos[g].copy(),
                                             wxyz=_mat_to_wxyz(data.geom_xmat[g]), **kw)
                self.n_static += 1

    def snapshot(self, data: mujoco.MjData) -> np.ndarray:
        """Copy of the moving bodies' poses, (n, 7) as xyz + wxyz; cheap, for the tick thread."""
        idx = self.bodies
        return np.hstack([data.xpos[idx], data.xquat[idx]])

    def push(self, poses: np.ndarray, tol: float = 1e-5) -> int:
        """Send the bodies whose pose changed, in one atomic batch; returns how many."""
        changed = [(b, p) for b, p in zip(self.bodies, poses)
                   if b not in self._last or np.max(np.abs(self._last[b] - p)) > tol]
        if not changed:
            return 0
        with self.server.atomic():
            for b, p in changed:
                h = self._handles[b]
                h.position = p[:3]
                h.wxyz = p[3:]
                self._last[b] = p.copy()
        return len(changed)


class TaskOverlay:
    """Path, start/goal markers, end-effector cursor and optional method overlays."""

    def __init__(self, server: viser.ViserServer, path_world: np.ndarray, root: str = "/task",
                 cursor_radius: float = 0.012):
        self.server = server
        p = np.asarray(path_world, dtype=float)
        self.path = server.scene.add_line_segments(
            f"{root}/path", np.stack([p[:-1], p[1:]], axis=1), colors=(20, 110, 230), thickness=7.0, thickness_units="screen")
        self.start = server.scene.add_icosphere(f"{root}/start", radius=0.02, color=(20, 110, 230),
                                                position=p[0])
        self.goal = server.scene.add_icosphere(f"{root}/goal", radius=0.025, color=(240, 140, 0),
                                               position=p[-1])
        self.cursor = server.scene.add_icosphere(f"{root}/cursor", radius=cursor_radius,
                                                 color=(250, 250, 250), opacity=0.8, position=p[0])
        self.ghost = server.scene.add_icosphere(f"{root}/ghost", radius=cursor_radius * 0.8,
                                                color=(200, 60, 200), opacity=0.45, visible=False)
        self.constraint = server.scene.add_point_cloud(
            f"{root}/constraint", points=p[:1].astype(np.float32), colors=(0, 180, 120),
            point_size=0.008, visible=False)
        self.trail = server.scene.add_point_cloud(
            f"{root}/trail", points=p[:1].astype(np.float32), colors=(250, 250, 250),
            point_size=0.004, visible=False)
        self._sent: dict = {}

    def set_visible(self, ghost: bool, constraint: bool, trail: bool = False) -> None:
        self.ghost.visible = ghost
        self.constraint.visible = constraint
        self.trail.visible = trail

    def update(self, cursor_world, ghost_world=None, constraint_world=None, trail_world=None) -> None:
        """Called from the render thread, inside the same atomic batch as the arm.
        Only what changed is sent: every message makes the browser draw a frame."""
        self._set(self.cursor, "position", cursor_world)
        if ghost_world is not None and self.ghost.visible:
            self._set(self.ghost, "position", ghost_world)
        if constraint_world is not None and self.constraint.visible and len(constraint_world):
            self._set(self.constraint, "points", constraint_world, np.float32)
        if trail_world is not None and self.trail.visible and len(trail_world):
            self._set(self.trail, "points", trail_world, np.float32)

    def _set(self, handle, prop: str, value, dtype=float) -> None:
        v = np.asarray(value, dtype=dtype)
        key = (id(handle), prop)
        old = self._sent.get(key)
        if old is not None and old.shape == v.shape and np.allclose(old, v, atol=1e-5):
            return
        self._sent[key] = v
        setattr(handle, prop, v)

    def remove(self) -> None:
        for h in (self.path, self.start, self.goal, self.cursor, self.ghost, self.constraint, self.trail):
            h.remove()


def look_camera(center, plane_axes_world, distance: float = 1.1, elevation_deg: float = 50.0,
                azimuth_deg: float = 0.0, base=(0.0, 0.0, 0.0)):
    """A camera for a task plane: behind the plane's first 'down' direction, raised by
    `elevation_deg` over it, so the second task axis reads as 'away' on screen;
    `azimuth_deg` turns the camera about the vertical through the centre (so the
    arm does not hide the path). Returns (position, look_at, world_up, cam_right, cam_up)."""
    c = np.asarray(center, dtype=float)
    e0, e1 = (np.asarray(v, dtype=float) for v in plane_axes_world)
    n = np.cross(e0, e1)
    n /= np.linalg.norm(n)
    if abs(n[2]) > 0.3:
        n = n if n[2] > 0 else -n            # a table-like plane: look from above
    elif n @ (c - np.asarray(base)) < 0:
        n = -n                                # a wall-like plane: look from the open side
    world_up = np.array([0.0, 0.0, 1.0])
    if abs(n[2]) > 0.3:
        el = np.radians(elevation_deg)
        pos = c + distance * (np.cos(el) * -e1 + np.sin(el) * n)
    else:                                     # head-on, a little from above
        pos = c + distance * n + 0.15 * distance * world_up
    a = np.radians(azimuth_deg)
    rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    pos = c + rz @ (pos - c)
    fwd = (c - pos) / np.linalg.norm(c - pos)
    right = np.cross(fwd, world_up)
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    return pos, c, world_up, right, up
