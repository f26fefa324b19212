"""Sensor models: RGB / thermal / depth cameras (MuJoCo rendering), a Livox-Avia-like LiDAR (ray casting),
IMU and odometry.

Frames: the vehicle frame (``base_link``) is x forward, y left, z up; sensor frames share its axes and
differ by the mounting offsets in ``conf/sim/default.yaml`` (``sensors.*.pos``).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2
import mujoco
import numpy as np
from omegaconf import DictConfig

from mammoth.sim.scene import G_CANOPY, G_OBSTACLE, SceneInfo
from mammoth.sim.world import GROUND_MATERIALS, World, bilinear


def quat_wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.array([q[1], q[2], q[3], q[0]], dtype=float)


class Cameras:
    """Off-screen renderers for the RGB, thermal and depth cameras of one model."""

    def __init__(self, model: mujoco.MjModel, world: World, info: SceneInfo, cfg: DictConfig,
                 rgb: bool = True, thermal: bool = True, depth: bool = False, seed: int = 0) -> None:
        self.model, self.world, self.info, self.cfg = model, world, info, cfg
        s = cfg.sensors
        # One renderer (GL context) per resolution; depth / segmentation are toggled per frame, which is
        # much cheaper than switching contexts.
        self._by_size: dict[tuple[int, int], mujoco.Renderer] = {}
        self.rgb_r = self._renderer(s.rgb.height, s.rgb.width) if (rgb or depth) else None
        self.depth_r = self.rgb_r if depth else None
        self.th_r = self._renderer(s.thermal.height, s.thermal.width) if thermal else None
        self.has = {"rgb": rgb, "thermal": thermal, "depth": depth}
        self._rng = np.random.default_rng(seed + 101)
        # Per-geom temperature: material temperature plus a fixed per-object offset (trees differ a bit).
        temps = np.array([cfg.materials[m].temperature for m in info.material_names])
        offs = np.random.default_rng(world.seed + 7).normal(0.0, 0.6, model.ngeom)
        self.geom_temp = np.where(info.geom_material >= 0, temps[np.maximum(info.geom_material, 0)] + offs, 0.0)
        self._pix_dirs: dict[tuple[int, int, float], np.ndarray] = {}
        self.last_kelvin: np.ndarray | None = None

    def _renderer(self, h: int, w: int) -> mujoco.Renderer:
        key = (int(h), int(w))
        if key not in self._by_size:
            self._by_size[key] = mujoco.Renderer(self.model, key[0], key[1])
        return self._by_size[key]

    def renderers(self) -> list[mujoco.Renderer]:
        return list(self._by_size.values())

    @staticmethod
    def _render(r: mujoco.Renderer, data: mujoco.MjData, camera: str, mode: str) -> np.ndarray:
        if mode == "depth":
            r.enable_depth_rendering()
        elif mode == "seg":
            r.enable_segmentation_rendering()
        else:
            r.disable_depth_rendering()
            r.disable_segmentation_rendering()
        r.update_scene(data, camera=camera)
        out = r.render()
        if mode != "rgb":
            r.disable_depth_rendering()
            r.disable_segmentation_rendering()
        return out

    def rgb(self, data: mujoco.MjData) -> np.ndarray:
        """(H, W, 3) uint8 image of the RGB camera under the model's current lighting."""
        assert self.has["rgb"] and self.rgb_r is not None, "rgb camera disabled"
        return self._render(self.rgb_r, data, "rgb", "rgb").copy()

    def depth(self, data: mujoco.MjData) -> np.ndarray:
        """(H, W) float32 depth in metres (along the optical axis) from the RGB camera, 0 = no return."""
        assert self.depth_r is not None, "depth camera disabled"
        d = self._render(self.depth_r, data, "rgb", "depth").astype(np.float32)
        d[d > self.cfg.sensors.depth.max_range] = 0.0
        return d

    def rgb_depth(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`rgb` and :meth:`depth` from one render pass (the depth camera is the RGB camera's depth
        buffer): the same two arrays, bit for bit, at the cost of one render instead of two."""
        assert self.has["rgb"] and self.rgb_r is not None and self.depth_r is self.rgb_r, "rgb/depth camera disabled"
        r = self.rgb_r
        r.disable_depth_rendering()
        r.disable_segmentation_rendering()
        r.update_scene(data, camera="rgb")
        # mujoco.Renderer has no public call for one render pass read back as colour *and* depth, so this and
        # seg_depth use its private _gl_context/_rect/_mjr_context (pyproject pins the MuJoCo range tested).
        if r._gl_context:
            r._gl_context.make_current()
        rgb = np.empty((r.height, r.width, 3), np.uint8)
        z = np.empty((r.height, r.width), np.float32)
        mujoco.mjr_render(r._rect, r.scene, r._mjr_context)
        mujoco.mjr_readPixels(rgb, z, r._rect, r._mjr_context)
        d = z_to_metres(r.model, z)
        if r._gl_context:  # EGL / OSMesa images come out upside down
            rgb, d = rgb[::-1], d[::-1]
        d = np.ascontiguousarray(d)
        d[d > self.cfg.sensors.depth.max_range] = 0.0
        return np.ascontiguousarray(rgb), d

    def _rays(self, h: int, w: int, fovy: float) -> np.ndarray:
        key = (h, w, fovy)
        if key not in self._pix_dirs:
            f = 0.5 * h / np.tan(np.deg2rad(fovy) / 2)
            u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
            self._pix_dirs[key] = np.stack([(u - w / 2) / f, -(v - h / 2) / f, -np.ones_like(u)], axis=-1)
        return self._pix_dirs[key]

    def thermal_kelvin(self, data: mujoco.MjData) -> np.ndarray:
        """(H, W) float32 scene temperature in kelvin seen by the thermal camera.

        Segmentation gives the object per pixel; ground pixels are back-projected with the depth buffer
        and looked up in the world's ground temperature map. Lighting does not enter at all."""
        assert self.th_r is not None, "thermal camera disabled"
        s = self.cfg.sensors.thermal
        gid, objtype, depth = seg_depth(self.th_r, data, "thermal")
        is_geom = objtype == int(mujoco.mjtObj.mjOBJ_GEOM)
        T = np.full(gid.shape, self.cfg.materials.sky.temperature, dtype=np.float64)
        valid = is_geom & (gid >= 0)
        T[valid] = self.geom_temp[gid[valid]]
        ground = valid & (gid == self.info.terrain_geom)
        if ground.any():
            cam = self.model.camera("thermal").id
            R = data.cam_xmat[cam].reshape(3, 3)
            p = data.cam_xpos[cam]
            rays = self._rays(*gid.shape, float(s.fovy))[ground] * depth[ground][:, None]
            pts = p + rays @ R.T
            T[ground] = bilinear(self.world.ground_temp, self.world.L, self.world.res, pts[:, 0], pts[:, 1])
        if s.blur_sigma > 0:
            T = cv2.GaussianBlur(T, (0, 0), s.blur_sigma)
        T = T + self._rng.normal(0.0, s.noise_k, T.shape)
        return T.astype(np.float32)

    def thermal(self, data: mujoco.MjData) -> np.ndarray:
        """(H, W) uint16 radiometric image: kelvin * ``sensors.thermal.scale`` (centikelvin by default)."""
        self.last_kelvin = self.thermal_kelvin(data)
        T = self.last_kelvin * float(self.cfg.sensors.thermal.scale)
        return np.clip(np.rint(T), 0, 65535).astype(np.uint16)

    def close(self) -> None:
        for r in self.renderers():
            r.close()


def z_to_metres(m: mujoco.MjModel, z: np.ndarray) -> np.ndarray:
    """Depth buffer of a perspective camera -> metric depth (float32), decoded exactly as
    :meth:`mujoco.Renderer.render` in depth mode does (reversed-Z perspective, MuJoCo >= 3.3)."""
    zfar = np.float32(m.vis.map.zfar * m.stat.extent)
    znear = np.float32(m.vis.map.znear * m.stat.extent)
    c = np.float32(-0.5) * (-(zfar + znear) / (zfar - znear)) - np.float32(0.5)
    d = np.float32(-0.5) * (-(np.float32(2) * zfar * znear) / (zfar - znear))
    return (d / (z.astype(np.float64) + c)).astype(np.float32)


def seg_depth(r: mujoco.Renderer, data: mujoco.MjData, camera: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One segmentation render read back with its depth buffer: (object id, object type, metric depth).

    Same decoding as :meth:`mujoco.Renderer.render` in segmentation and depth mode, but one render
    pass instead of two (the thermal camera needs both)."""
    r.update_scene(data, camera=camera)
    scene = r.scene
    flags = scene.flags.copy()
    try:
        scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        if r._gl_context:
            r._gl_context.make_current()
        h, w = r.height, r.width
        rgb = np.empty((h, w, 3), np.uint8)
        z = np.empty((h, w), np.float32)
        mujoco.mjr_render(r._rect, scene, r._mjr_context)
        mujoco.mjr_readPixels(rgb, z, r._rect, r._mjr_context)
    finally:
        np.copyto(scene.flags, flags)
    depth = z_to_metres(r.model, z)
    im = rgb.astype(np.uint32)
    segimage = im[..., 0] + im[..., 1] * 256 + im[..., 2] * 65536
    n = scene.ngeom
    lut = np.full((n + 1, 2), -1, np.int32)
    for g in scene.geoms[:n]:
        if g.segid != -1:
            lut[g.segid + 1] = (g.objid, g.objtype)
    out = lut[np.minimum(segimage, n)]
    if r._gl_context:  # EGL / OSMesa images come out upside down
        out, depth = out[::-1], depth[::-1]
    return out[..., 0], out[..., 1], np.ascontiguousarray(depth)


def thermal_to_uint8(mono16: np.ndarray, scale: float = 100.0, t_min: float = 280.0, t_max: float = 305.0) -> np.ndarray:
    """Fixed-range normalisation of a mono16 thermal image to uint8 (for viewing / 8-bit consumers)."""
    k = mono16.astype(np.float32) / scale
    return np.clip((k - t_min) / (t_max - t_min) * 255.0, 0, 255).astype(np.uint8)


class Lidar:
    """Livox-Avia-like LiDAR: non-repetitive rosette scan inside a 70.4 x 77.2 degree FOV.

    Rays are cast against the obstacles with ``mj_multiRay`` (analytic primitives, fast) and against the
    heightfield with a vectorised ray march plus secant refinement in numpy (MuJoCo's hfield ray test
    costs ~30 us per ray at this resolution). Intensity is material reflectivity times the cosine of the
    incidence angle, scaled to 0..255 like Livox reflectivity.
    """

    def __init__(self, model: mujoco.MjModel, world: World, info: SceneInfo, cfg: DictConfig,
                 points_per_scan: int | None = None, seed: int = 0) -> None:
        self.model, self.world, self.info, self.cfg = model, world, info, cfg
        lc = cfg.sensors.lidar
        self.n = int(points_per_scan or lc.points_per_scan)
        if not 0 < self.n <= int(lc.max_points):
            raise ValueError(f"points_per_scan must be in 1..{lc.max_points}")
        self.site = model.site("lidar").id
        self._k = 0  # global point counter: the pattern never repeats between scans
        self._rng = np.random.default_rng(seed + 202)
        self.geomgroup = np.zeros(6, np.uint8)
        self.geomgroup[[G_OBSTACLE, G_CANOPY]] = 1
        refl = np.array([cfg.materials[m].reflectivity for m in info.material_names])
        self.geom_refl = np.where(info.geom_material >= 0, refl[np.maximum(info.geom_material, 0)], 0.0)
        self.ground_refl = np.array([cfg.materials[m].reflectivity for m in GROUND_MATERIALS])
        self.hmax = float(world.height.max())
        self.cand = np.nonzero(np.isin(model.geom_group, [G_OBSTACLE, G_CANOPY]))[0]
        lc_ = cfg.sensors.lidar
        # Cone that contains the whole (elliptic) FOV, with a small margin.
        self.half_cone = float(np.radians(max(lc_.fov_h, lc_.fov_v) / 2 + 2.0))

    def pattern(self, n: int | None = None) -> np.ndarray:
        """Next ``n`` unit ray directions (sensor frame) of the rosette; advances the pattern."""
        lc = self.cfg.sensors.lidar
        n = self.n if n is None else n
        k = self._k + np.arange(n)
        self._k += n
        t = k * (float(lc.scan_period) / self.n)
        w1 = 2 * np.pi * float(lc.rosette_freq)
        w2 = w1 * float(lc.prism_ratio)
        # Two counter-rotating Risley prisms: the beam traces a rosette that fills the FOV disc.
        u = 0.5 * (np.cos(w1 * t) + np.cos(w2 * t))
        v = 0.5 * (np.sin(w1 * t) + np.sin(w2 * t))
        az = u * np.deg2rad(lc.fov_h) / 2
        el = v * np.deg2rad(lc.fov_v) / 2
        return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)

    def scan(self, data: mujoco.MjData) -> np.ndarray:
        """One scan as (M, 4) float32 x, y, z, intensity in the LiDAR frame (M <= points_per_scan;
        rays without a return inside ``max_range`` are dropped, as the real sensor does)."""
        lc = self.cfg.sensors.lidar
        dirs_s = self.pattern()
        R = data.site_xmat[self.site].reshape(3, 3)
        o = data.site_xpos[self.site].copy()
        dirs = dirs_s @ R.T
        rmax = float(lc.max_range)
        # Obstacles (groups 1, 2) with MuJoCo's analytic ray tests. mj_multiRay tests every geom for every
        # ray, so geoms outside the FOV cone or range are parked in an unused group for this call.
        gid = np.full(self.n, -1, np.int32)
        dist = np.full(self.n, -1.0)
        nrm = np.zeros(3 * self.n)
        m = self.model
        rel = data.geom_xpos[self.cand] - o
        dc = np.linalg.norm(rel, axis=1)
        rb = m.geom_rbound[self.cand]
        cosang = (rel @ R[:, 0]) / np.maximum(dc, 1e-9)
        ang = np.arccos(np.clip(cosang, -1, 1)) - np.arcsin(np.clip(rb / np.maximum(dc, 1e-9), 0, 1))
        visible = (dc - rb < rmax) & ((ang < self.half_cone) | (dc < rb))
        hidden = self.cand[~visible]
        saved = m.geom_group[hidden].copy()
        m.geom_group[hidden] = 5
        try:
            mujoco.mj_multiRay(m, data, o, np.ascontiguousarray(dirs).ravel(), self.geomgroup, 1, -1,
                               gid, dist, nrm, self.n, rmax)
        finally:
            m.geom_group[hidden] = saved
        dist[(dist < 0) | (gid < 0)] = np.inf
        # Terrain by ray marching.
        tg = self._march(o, dirs, np.minimum(dist, rmax))
        use_ground = tg < dist
        r = np.where(use_ground, tg, dist)
        ok = np.isfinite(r) & (r <= rmax) & (r >= float(lc.min_range))
        nrm = nrm.reshape(-1, 3)
        pts_w = o + dirs * r[:, None]
        refl = np.where(use_ground, 0.0, self.geom_refl[np.maximum(gid, 0)])
        if use_ground.any():
            g = use_ground & ok
            px, py = pts_w[g, 0], pts_w[g, 1]
            e = self.world.res
            hx = (self.world.height_at(px + e, py) - self.world.height_at(px - e, py)) / (2 * e)
            hy = (self.world.height_at(px, py + e) - self.world.height_at(px, py - e)) / (2 * e)
            n_g = np.stack([-hx, -hy, np.ones_like(hx)], 1)
            nrm[g] = n_g / np.linalg.norm(n_g, axis=1, keepdims=True)
            refl[g] = self.ground_refl[self.world.sample(self.world.material, pts_w[g, :2])]
        cosi = np.abs(np.einsum("ij,ij->i", nrm, dirs))
        inten = np.clip(refl * (0.3 + 0.7 * cosi) * float(lc.intensity_scale), 0, 255)
        r_noisy = r[ok] + self._rng.normal(0, float(lc.range_noise), int(ok.sum()))
        pts_s = dirs_s[ok] * r_noisy[:, None]
        return np.concatenate([pts_s, inten[ok, None]], axis=1).astype(np.float32)

    def _march(self, o: np.ndarray, dirs: np.ndarray, tmax: np.ndarray) -> np.ndarray:
        """Distance along each ray to the heightfield (inf if none before ``tmax``)."""
        lc = self.cfg.sensors.lidar
        w = self.world
        step = float(lc.march_step)
        hit = np.full(len(dirs), np.inf)
        tmax = np.where(np.isfinite(tmax), tmax, float(lc.max_range))
        # Rays pointing up from above the highest terrain can never hit it.
        active = np.nonzero(~((dirs[:, 2] >= 0) & (o[2] > self.hmax)))[0]
        f_prev = o[2] - w.height_at(np.full(len(active), o[0]), np.full(len(active), o[1]))
        t = step
        chunk = 16
        while len(active) and t <= float(lc.max_range) + step:
            ts = t + step * np.arange(chunk)
            D = dirs[active]
            X = o[0] + D[:, :1] * ts
            Y = o[1] + D[:, 1:2] * ts
            Z = o[2] + D[:, 2:3] * ts
            F = Z - w.height_at(X, Y)
            below = F <= 0
            first = np.where(below.any(1), below.argmax(1), -1)
            got = first >= 0
            if got.any():
                j = first[got]
                f1 = F[got, j]
                f0 = np.where(j > 0, F[got, np.maximum(j - 1, 0)], f_prev[got])
                t1 = ts[j]
                t0 = t1 - step
                th = t0 + step * f0 / np.maximum(f0 - f1, 1e-9)
                idx = active[got]
                hit[idx] = np.where(th <= tmax[idx], th, np.inf)
            # Keep rays that have not hit, are inside the world, below the peak or descending, and
            # have not passed their obstacle distance.
            tend = ts[-1]
            xe, ye, ze = X[:, -1], Y[:, -1], Z[:, -1]
            keep = ~got & (np.abs(xe) < w.L) & (np.abs(ye) < w.L) & ((ze <= self.hmax) | (D[:, 2] < 0)) \
                & (tend < tmax[active])
            f_prev = F[keep, -1]
            active = active[keep]
            t = tend + step
        return hit


class Imu:
    """Accelerometer (specific force, includes gravity: +9.81 m/s^2 on z at rest) and gyro on the chassis."""

    def __init__(self, model: mujoco.MjModel, cfg: DictConfig, seed: int = 0) -> None:
        self.cfg = cfg
        self.acc = model.sensor("acc").adr[0]
        self.gyr = model.sensor("gyro").adr[0]
        self.site = model.site("imu").id
        self._rng = np.random.default_rng(seed + 303)

    def sample(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(linear_acceleration, angular_velocity, orientation_xyzw) in the IMU frame."""
        ic = self.cfg.sensors.imu
        a = data.sensordata[self.acc:self.acc + 3] + self._rng.normal(0, ic.accel_noise, 3)
        g = data.sensordata[self.gyr:self.gyr + 3] + self._rng.normal(0, ic.gyro_noise, 3)
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, data.site_xmat[self.site])
        return a.copy(), g.copy(), quat_wxyz_to_xyzw(q)


def odometry(model: mujoco.MjModel, data: mujoco.MjData, body: int) -> dict[str, np.ndarray]:
    """Ground-truth odometry of the free-floating ``body``: world pose and body-frame twist
    (ROS nav_msgs/Odometry convention: twist in ``child_frame_id``)."""
    j = model.body_jntadr[body]
    dof = model.jnt_dofadr[j]
    R = data.xmat[body].reshape(3, 3)
    # Free joint: linear velocity is in the world frame, angular velocity in the body frame.
    lin = R.T @ data.qvel[dof:dof + 3]
    ang = data.qvel[dof + 3:dof + 6].copy()
    q = data.xquat[body]
    return {"position": data.xpos[body].copy(), "orientation_xyzw": quat_wxyz_to_xyzw(q),
            "linear_velocity": lin, "angular_velocity": ang}
