"""Pure conversions from a compiled ``MjModel`` to what the viewer draws: meshes and transforms.

The scene tree the viewer builds mirrors MuJoCo's kinematic tree one level deep: one frame node
per body, posed in world coordinates each frame from ``xpos``/``xquat``, and under it one mesh
node per visual geom, posed once in the body frame from ``geom_pos``/``geom_quat``. A frame
update is then ``nbody`` transforms, whatever the number of geoms or mesh vertices.

Why not ``mjviser``: we evaluated it (0.0.14, Apache-2.0; it fits our pins). It is a whole viewer
with its own GUI, it rescales the model's ``vis`` settings in its constructor (a side effect on the
embodiment's shared ``MjModel``), and it draws one copy of the model, so the translucent ghost
robot of the UPP overlay would need a second full scene. The conversions we need are small, so
they live here, as plain functions over arrays that tests check against MuJoCo's own
``geom_xpos``/``geom_xmat``.

Which geoms are drawn: everything on the world body (the floor and the scene), the geoms below
group 3 of bodies outside the robot's tree (a task scene's props, tables and people: the robot is
the first tree under the world body), and on the robot the geoms of its *visual group*: the
highest geom group below 3 that its bodies use. MuJoCo's
convention puts collision geoms in group 3; our converted real robots keep visual meshes in group
1 and collision meshes in group 0, the built-ins draw group 2 and contact spheres in group 3.
Hidden geoms (alpha 0) are never drawn. Height fields are not drawn (no robot or scene uses one).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import trimesh
from jaxtyping import Float, Int

from hexjax.embodiment import state as part_state
from hexjax.embodiment.robot import Embodiment
from hexjax.errors import ConfigError

COLLISION_GROUP = 3  # MuJoCo's convention: groups >= 3 are hidden by default
INFINITE_PLANE_HALF_SIZE = 25.0  # m; a plane of size 0 is infinite in MuJoCo, drawn this large
_SPHERE_SUBDIVISIONS = 2  # icosphere of 320 faces: smooth at humanoid scale, cheap to send
_ROUND_SECTIONS = 16  # segments around capsules and cylinders
_DEFAULT_GEOM_RGBA = np.array([0.5, 0.5, 0.5, 1.0], np.float32)  # MuJoCo's unset geom colour


@dataclass(frozen=True, eq=False)
class GeomVisual:
    """One drawable geom: a triangle mesh in the geom frame, its pose in its body, its colour."""

    geom: int
    body: int
    vertices: Float[np.ndarray, "V 3"]
    faces: Int[np.ndarray, "F 3"]
    rgba: Float[np.ndarray, " 4"]  # in [0, 1]
    pos: Float[np.ndarray, " 3"]  # geom origin in the body frame
    wxyz: Float[np.ndarray, " 4"]  # geom orientation in the body frame (MuJoCo and viser order)

    @property
    def rgb_uint8(self) -> tuple[int, int, int]:
        r, g, b = np.clip(np.round(self.rgba[:3] * 255), 0, 255).astype(int)
        return int(r), int(g), int(b)


def geom_rgba(m: mujoco.MjModel, geom: int) -> Float[np.ndarray, " 4"]:
    """The colour MuJoCo draws a geom in: its material's, unless the geom sets its own rgba."""
    rgba = m.geom_rgba[geom].astype(np.float32)
    matid = int(m.geom_matid[geom])
    if matid >= 0 and np.allclose(rgba, _DEFAULT_GEOM_RGBA):
        return m.mat_rgba[matid].astype(np.float32)
    return rgba


def geom_mesh(
    m: mujoco.MjModel, geom: int
) -> tuple[Float[np.ndarray, "V 3"], Int[np.ndarray, "F 3"]] | None:
    """A triangle mesh of one geom in its own frame, or None for a type the viewer does not draw.

    Primitive sizes follow MuJoCo's ``geom_size`` meaning: half-lengths for boxes, capsule and
    cylinder (radius, half-height) along the geom's z axis, ellipsoid semi-axes, plane half-sizes.
    """
    kind = mujoco.mjtGeom(int(m.geom_type[geom]))
    size = m.geom_size[geom]
    G = mujoco.mjtGeom
    if kind == G.mjGEOM_PLANE:
        hx, hy = (float(s) if s > 0 else INFINITE_PLANE_HALF_SIZE for s in size[:2])
        vertices = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], float)
        return vertices.astype(np.float32), np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    if kind == G.mjGEOM_MESH:
        mesh = int(m.geom_dataid[geom])
        v0, nv = int(m.mesh_vertadr[mesh]), int(m.mesh_vertnum[mesh])
        f0, nf = int(m.mesh_faceadr[mesh]), int(m.mesh_facenum[mesh])
        # Compiled mesh vertices are already in the geom frame (MuJoCo recentres the mesh and
        # folds the offset into geom_pos/geom_quat); face indices are local to the mesh.
        return (
            m.mesh_vert[v0 : v0 + nv].astype(np.float32),
            m.mesh_face[f0 : f0 + nf].astype(np.int32),
        )
    if kind == G.mjGEOM_SPHERE:
        shape = trimesh.creation.icosphere(_SPHERE_SUBDIVISIONS, radius=float(size[0]))
    elif kind == G.mjGEOM_ELLIPSOID:
        shape = trimesh.creation.icosphere(_SPHERE_SUBDIVISIONS, radius=1.0)
        shape.apply_scale(size[:3])
    elif kind == G.mjGEOM_CAPSULE:
        shape = trimesh.creation.capsule(
            height=2.0 * float(size[1]), radius=float(size[0]), count=[_ROUND_SECTIONS] * 2
        )
    elif kind == G.mjGEOM_CYLINDER:
        shape = trimesh.creation.cylinder(
            radius=float(size[0]), height=2.0 * float(size[1]), sections=_ROUND_SECTIONS
        )
    elif kind == G.mjGEOM_BOX:
        shape = trimesh.creation.box(extents=2.0 * size[:3])
    else:
        return None
    return np.asarray(shape.vertices, np.float32), np.asarray(shape.faces, np.int32)


def robot_tree(m: mujoco.MjModel) -> np.ndarray:
    """(nbody,) bool: the bodies of the robot, the first kinematic tree under the world body."""
    if m.nbody < 2:
        return np.zeros(m.nbody, bool)
    return m.body_rootid == m.body_rootid[1]


def visual_group(m: mujoco.MjModel) -> int:
    """The geom group holding the robot's visuals: the highest group below 3 its bodies use."""
    robot = robot_tree(m)[m.geom_bodyid] & (m.geom_group < COLLISION_GROUP)
    if not robot.any():
        raise ConfigError(
            "the model has no robot geom in groups 0-2; the viewer draws those (group 3 and above "
            "hold collision geoms by MuJoCo convention): pass `groups=` explicitly"
        )
    return int(m.geom_group[robot].max())


def drawn_geoms(m: mujoco.MjModel, groups: tuple[int, ...] | None = None) -> list[int]:
    """Geoms the viewer draws: world-body geoms, props (geoms below group 3 outside the robot's
    tree) and robot geoms in ``groups`` (module doc)."""
    if groups is None:
        groups = (visual_group(m),)
    robot = robot_tree(m)
    keep = []
    for g in range(m.ngeom):
        if geom_rgba(m, g)[3] <= 0:
            continue
        body, group = int(m.geom_bodyid[g]), int(m.geom_group[g])
        prop = not robot[body] and group < COLLISION_GROUP
        if body == 0 or prop or group in groups:
            keep.append(g)
    return keep


def model_visuals(m: mujoco.MjModel, groups: tuple[int, ...] | None = None) -> list[GeomVisual]:
    """Every drawn geom of the model as a :class:`GeomVisual` (skipping undrawable types)."""
    visuals = []
    for g in drawn_geoms(m, groups):
        mesh = geom_mesh(m, g)
        if mesh is None:
            continue
        visuals.append(
            GeomVisual(
                geom=g,
                body=int(m.geom_bodyid[g]),
                vertices=mesh[0],
                faces=mesh[1],
                rgba=geom_rgba(m, g),
                pos=m.geom_pos[g].astype(np.float32),
                wxyz=m.geom_quat[g].astype(np.float32),
            )
        )
    return visuals


def state_qpos(
    emb: Embodiment,
    state: Float[np.ndarray, "... P Ds"],
    base_qpos: Float[np.ndarray, "... nq"] | None = None,
) -> Float[np.ndarray, "... nq"]:
    """Generalised positions from canonical part states: joint angles written over a base qpos.

    The position entries of the part state are qpos entries (``PartLayout.state_index`` holds
    their addresses), so this inverts ``read_state`` for every joint. Whatever the state does not
    hold (the floating base) comes from ``base_qpos``, by default the stand keyframe.
    """
    index = part_state.layout(emb).state_index  # (P, D) into [qpos, qvel, sensors]
    is_qpos = (index >= 0) & (index < emb.mj_model.nq)  # (P, D) the joint-position entries
    state = np.asarray(state)
    base = emb.default_qpos if base_qpos is None else np.asarray(base_qpos)
    qpos = np.array(np.broadcast_to(base, (*state.shape[:-2], emb.mj_model.nq)), np.float64)
    qpos[..., index[is_qpos]] = state[..., is_qpos]
    return qpos


def body_names(m: mujoco.MjModel) -> list[str]:
    """A unique, scene-path-safe name per body (``body_<id>`` where a body has no name)."""
    names = []
    for b in range(m.nbody):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or f"body_{b}"
        names.append(f"{b:02d}_" + "".join(c if c.isalnum() or c in "-_" else "_" for c in name))
    return names


def body_poses(
    m: mujoco.MjModel, qpos: Float[np.ndarray, "T nq"]
) -> tuple[Float[np.ndarray, "T nbody 3"], Float[np.ndarray, "T nbody 4"]]:
    """World poses (position, wxyz) of every body for each row of generalised positions.

    Runs C MuJoCo's ``mj_kinematics`` per row; an episode of a few thousand steps takes well
    under a second, so the replay computes all poses once, up front.
    """
    qpos = np.atleast_2d(np.asarray(qpos, np.float64))
    if qpos.shape[-1] != m.nq:
        raise ConfigError(f"qpos has {qpos.shape[-1]} entries per step; this model needs {m.nq}")
    data = mujoco.MjData(m)
    pos = np.empty((len(qpos), m.nbody, 3), np.float32)
    wxyz = np.empty((len(qpos), m.nbody, 4), np.float32)
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(m, data)
        pos[t], wxyz[t] = data.xpos, data.xquat
    return pos, wxyz


def mat_to_wxyz(mat: Float[np.ndarray, "... 3 3"]) -> Float[np.ndarray, "... 4"]:
    """Unit quaternions (w, x, y, z) of rotation matrices (for data that carries only ``xmat``)."""
    mat = np.asarray(mat, np.float64)
    flat = mat.reshape(-1, 9)
    out = np.empty((len(flat), 4))
    for i, row in enumerate(flat):
        mujoco.mju_mat2Quat(out[i], row)
    return out.reshape(*mat.shape[:-2], 4).astype(np.float32)


def quat_rotate(
    wxyz: Float[np.ndarray, "... 4"], v: Float[np.ndarray, "... 3"]
) -> Float[np.ndarray, "... 3"]:
    """Rotate vectors by unit quaternions: ``v + 2w (u x v) + 2u x (u x v)``, ``u`` = (x, y, z)."""
    w, u = wxyz[..., :1], wxyz[..., 1:]
    uv = np.cross(u, v)
    return v + 2.0 * w * uv + 2.0 * np.cross(u, uv)


def quat_multiply(a: Float[np.ndarray, "... 4"], b: Float[np.ndarray, "... 4"]) -> np.ndarray:
    """Hamilton product ``a * b`` of (w, x, y, z) quaternions: rotate by ``b``, then by ``a``."""
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    v = aw * bv + bw * av + np.cross(av, bv)
    return np.concatenate([w, v], axis=-1)


def world_vertices(
    visual: GeomVisual, body_pos: Float[np.ndarray, " 3"], body_wxyz: Float[np.ndarray, " 4"]
) -> Float[np.ndarray, "V 3"]:
    """The geom's vertices in world coordinates: what the browser computes from the scene tree."""
    in_body = visual.pos + quat_rotate(visual.wxyz, visual.vertices)
    return body_pos + quat_rotate(body_wxyz, in_body)
