"""Headless, fast offscreen rendering of a robosuite scene with ``mujoco.Renderer``.

Rendering dominates CPU cost here (software GL), so shadows, reflections and MSAA are off
unless asked for, and the robot can be drawn with what it collides with instead of its
182k-triangle visual meshes (``robot_mesh="full"``): its collision meshes recoloured like its
visual meshes (``"lowpoly"``, 14.6k triangles), or the convex hulls of those, which is what
MuJoCo collides with (``"hull"``, the default). A hull is drawn only where it has fewer
triangles than its mesh: on the Panda that is link 1 alone, whose 12.5k-triangle collision
mesh becomes 3.2k (it is a small part of any frame, so most of those triangles are smaller
than a pixel). No choice touches physics.

Geoms whose bounding sphere lies wholly outside a camera's view frustum are left out of
that camera's scene (``cull=True``): llvmpipe transforms every vertex it is given, seen or
not, and the wrist camera sees a small part of the scene. With shadows and reflections off
nothing outside the frustum can change a pixel, so the images are bit-identical
(``tests/test_render_paths.py``).

Round geoms and boxes are tessellated coarsely (``tessellation="coarse"``, the default):
llvmpipe pays per vertex, and MuJoCo's defaults (28 slices by 16 stacks, box faces as 4x4
quads) cost more than the draw calls themselves. Only ``model.vis.quality`` changes.
"""

from __future__ import annotations

import weakref

import mujoco
import numpy as np

from flowvla_bench.sim import gl_contexts

# robosuite names the Panda's pedestal "fixed_mount0_": its visual mesh alone has 33k triangles
ROBOT_PREFIXES = ("robot0_", "gripper0_", "mount0_", "fixed_mount0_")
VISUAL_GROUP, COLLISION_GROUP, HIDDEN_GROUP = 1, 0, 5
ROBOT_MESHES = ("hull", "lowpoly", "full")
# vis.quality (numquads, numslices, numstacks); None keeps the model's own (MuJoCo: 4, 28, 16)
TESSELLATIONS = {"coarse": (1, 16, 6), "full": None}


def make_fast(model: mujoco.MjModel, shadows: bool = False, msaa: bool = False) -> None:
    """Turn off the costly defaults: shadow maps and multisampling (must precede contexts)."""
    if not shadows:
        model.light_castshadow[:] = 0
    if not msaa:
        model.vis.quality.offsamples = 0


def check_robot_mesh(robot_mesh: str) -> None:
    if robot_mesh not in ROBOT_MESHES:
        raise ValueError(f"robot_mesh must be one of {ROBOT_MESHES}, got {robot_mesh!r}")


def check_tessellation(tessellation: str) -> None:
    if tessellation not in TESSELLATIONS:
        raise ValueError(f"tessellation must be one of {tuple(TESSELLATIONS)}, "
                         f"got {tessellation!r}")


def set_tessellation(model: mujoco.MjModel, tessellation: str) -> None:
    """Coarsen MuJoCo's tessellation of primitives (must precede contexts)."""
    check_tessellation(tessellation)
    if TESSELLATIONS[tessellation] is not None:
        q = model.vis.quality
        q.numquads, q.numslices, q.numstacks = TESSELLATIONS[tessellation]


def use_lowpoly_robot(model: mujoco.MjModel) -> None:
    """Draw robot bodies with their collision meshes, recoloured like their visual meshes.

    A body with no visual geom of its own (the pedestal's feet and controller box) takes the
    colour of its part (robot, gripper, mount). Only ``geom_group`` and ``geom_rgba`` change,
    which physics never reads.
    """
    part = {}
    for b in range(model.nbody):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or ""
        prefix = next((p for p in ROBOT_PREFIXES if name.startswith(p)), None)
        if prefix is not None:
            part[b] = prefix
    colour: dict[int | str, np.ndarray] = {}
    for g in range(model.ngeom):
        body = int(model.geom_bodyid[g])
        if body in part and model.geom_group[g] == VISUAL_GROUP:
            mat = model.geom_matid[g]
            rgba = np.array(model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[g])
            colour.setdefault(body, rgba)
            colour.setdefault(part[body], rgba)
            model.geom_group[g] = HIDDEN_GROUP
    for g in range(model.ngeom):
        body = int(model.geom_bodyid[g])
        if body in part and model.geom_group[g] == COLLISION_GROUP:
            model.geom_rgba[g] = colour.get(body, colour.get(part[body], (0.85, 0.85, 0.87, 1.0)))
            model.geom_group[g] = VISUAL_GROUP


def robot_hulls(model: mujoco.MjModel) -> dict[int, int]:
    """Drawn robot mesh geoms whose convex hull has fewer faces than the mesh: geom id ->
    the hull's scene dataid."""
    hulls = {}
    for g in np.flatnonzero((model.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
                            & (model.geom_group == VISUAL_GROUP)):
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[g]) or ""
        mesh = int(model.geom_dataid[g])
        graph = model.mesh_graphadr[mesh]
        if body.startswith(ROBOT_PREFIXES) and graph >= 0 and \
                model.mesh_graph[graph + 1] < model.mesh_facenum[mesh]:
            hulls[int(g)] = 2 * mesh + 1
    return hulls


def _draw_hulls(scene: mujoco.MjvScene, hulls: dict[int, int]) -> None:
    """Point the scene's geoms of ``hulls`` at their convex hulls. The scene lists model
    geoms in id order, so the search stops past the largest id."""
    last, left = max(hulls), len(hulls)
    for k in range(scene.ngeom):
        geom = scene.geoms[k]
        if geom.objtype != mujoco.mjtObj.mjOBJ_GEOM:
            continue
        if geom.objid in hulls:
            geom.dataid = hulls[geom.objid]
            left -= 1
        if not left or geom.objid >= last:
            return


class SceneRenderer:
    """Renders named cameras of one MuJoCo model/data pair to upright uint8 images."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, height: int, width: int,
                 robot_mesh: str = "hull", reflections: bool = False, cull: bool = True,
                 tessellation: str = "coarse"):
        check_robot_mesh(robot_mesh)
        set_tessellation(model, tessellation)
        make_fast(model)
        if robot_mesh in ("lowpoly", "hull"):
            use_lowpoly_robot(model)
        # geom id -> the scene dataid of its mesh's convex hull (MuJoCo's scene geoms name
        # mesh m as 2m and its hull as 2m + 1)
        self._hulls = robot_hulls(model) if robot_mesh == "hull" else {}
        self.model, self.data = model, data
        self._size = (height, width)
        # One GL context per camera drawn in one call (``render_many``), made on first use
        self._contexts: list[mujoco.Renderer] = []
        self._renderer = self._context(0)
        self._finalizer = weakref.finalize(self, gl_contexts.free, self._contexts)
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = 0
        self._option.geomgroup[VISUAL_GROUP] = 1
        self._option.geomgroup[2] = 1
        self._reflections = reflections
        self.cull = cull and not reflections and not model.light_castshadow.any()
        self._cameras: dict[str, int] = {}
        self._drawn: list[mujoco.Renderer] = []  # contexts drawn and not yet read back

    def _outside(self, camera: str) -> np.ndarray:
        """Geoms whose bounding sphere is wholly outside the camera's frustum (side planes
        and behind the camera; the near and far planes are not used, which only keeps more)."""
        m, d = self.model, self.data
        cam = self._cameras.get(camera)
        if cam is None:
            cam = self._cameras[camera] = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam < 0:
            return np.zeros(0, dtype=np.int64)
        local = (d.geom_xpos - d.cam_xpos[cam]) @ d.cam_xmat[cam].reshape(3, 3)
        depth = -local[:, 2]  # MuJoCo cameras look down their -z axis
        ty = np.tan(np.deg2rad(m.cam_fovy[cam]) / 2)
        tx = ty * self.width / self.height
        r = m.geom_rbound
        out = ((np.abs(local[:, 0]) - tx * depth) / np.sqrt(1 + tx * tx) > r) | (
            (np.abs(local[:, 1]) - ty * depth) / np.sqrt(1 + ty * ty) > r) | (depth < -r)
        return np.flatnonzero(out & (r > 0) & (m.geom_group != HIDDEN_GROUP))

    @property
    def height(self) -> int:
        return self._renderer.height

    @property
    def width(self) -> int:
        return self._renderer.width

    def _context(self, slot: int) -> mujoco.Renderer:
        while len(self._contexts) <= slot:
            self._contexts.append(gl_contexts.new_context(self.model, *self._size))
        return self._contexts[slot]

    def _update(self, camera: str, renderer: mujoco.Renderer | None = None) -> None:
        renderer = renderer or self._renderer
        # geom_group is read by mjv_updateScene only (never by physics): hide the geoms
        # outside the frustum while the scene is built, then put the groups back
        outside = self._outside(camera) if self.cull else np.zeros(0, dtype=np.int64)
        groups = self.model.geom_group[outside].copy()
        self.model.geom_group[outside] = HIDDEN_GROUP
        try:
            renderer.update_scene(self.data, camera=camera, scene_option=self._option)
        finally:
            self.model.geom_group[outside] = groups
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = self._reflections
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
        if self._hulls:
            _draw_hulls(renderer.scene, self._hulls)

    def render(self, camera: str) -> np.ndarray:
        self._update(camera)
        return self._renderer.render().copy()

    def render_many(self, cameras: list[str]) -> list[np.ndarray]:
        """The images of several cameras, the same pixels as ``render`` of each.

        Each camera draws in its own GL context, and all are drawn before any is read back:
        llvmpipe rasterises a context's frame on its worker threads once the next context
        is made current, while this thread already builds the next camera's frame. One
        context drawing both into one framebuffer side by side would be cheaper still, but
        llvmpipe's rasteriser is not exact under a shifted viewport.
        """
        self.draw(cameras)
        return self.read()

    def draw(self, cameras: list[str]) -> None:
        """Build and submit the cameras' frames; ``read`` returns them. Between the two,
        llvmpipe rasterises on its own threads while this one does other work."""
        contexts = [self._context(slot) for slot in range(len(cameras))]
        for renderer, camera in zip(contexts, cameras, strict=True):
            self._update(camera, renderer)
            renderer._gl_context.make_current()
            mujoco.mjr_render(renderer._rect, renderer._scene, renderer._mjr_context)
        from OpenGL import GL  # after mujoco's GL backend has chosen PyOpenGL's platform

        GL.glFlush()  # submit the last context's frame too (making another current does)
        self._drawn = contexts

    def read(self) -> list[np.ndarray]:
        """The frames of the last ``draw``, in its camera order."""
        images = []
        for renderer in self._drawn:
            renderer._gl_context.make_current()
            image = np.empty((*self._size, 3), dtype=np.uint8)
            mujoco.mjr_readPixels(image, None, renderer._rect, renderer._mjr_context)
            images.append(np.flipud(image).copy())
        self._drawn = []
        return images

    def render_depth_and_bodies(self, camera: str) -> tuple[np.ndarray, np.ndarray]:
        """Metric depth and the body drawn at each pixel, upright like ``render``.

        Depth (float32, m) is the distance along the camera's viewing axis (MuJoCo cameras
        look down their ``-z`` axis), not along the ray. Bodies are int32 MuJoCo body ids,
        -1 where no geometry is drawn (background). The same geom groups as ``render`` are
        drawn, so both images show the same surfaces.
        """
        self._update(camera)
        r = self._renderer
        try:
            r.enable_depth_rendering()
            depth = r.render().copy()
            r.enable_segmentation_rendering()
            seg = r.render()
        finally:
            r.disable_segmentation_rendering()
            r.disable_depth_rendering()
        objid, objtype = seg[..., 0], seg[..., 1]
        body = np.full(objid.shape, -1, dtype=np.int32)
        geom = objtype == int(mujoco.mjtObj.mjOBJ_GEOM)
        body[geom] = self.model.geom_bodyid[objid[geom]]
        site = objtype == int(mujoco.mjtObj.mjOBJ_SITE)
        body[site] = self.model.site_bodyid[objid[site]]
        depth[body < 0] = np.inf  # nothing drawn: the background is infinitely far
        return depth, body

    def close(self) -> None:
        self._finalizer()
