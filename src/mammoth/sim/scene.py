"""Compile a :class:`~mammoth.sim.world.World` plus the vehicle into a MuJoCo model."""

from __future__ import annotations

import os
from dataclasses import dataclass

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2
import mujoco
import numpy as np
from omegaconf import DictConfig

from mammoth.sim.vehicle import WHEELS, actuator_xml, vehicle_xml
from mammoth.sim.world import GROUND_MATERIALS, World

# Geom groups: 0 terrain, 1 solid obstacles, 2 visual-only canopy, 3 vehicle (hidden from its sensors).
G_TERRAIN, G_OBSTACLE, G_CANOPY, G_VEHICLE = 0, 1, 2, 3


@dataclass
class SceneInfo:
    """Ids the simulator needs to interpret the compiled model."""

    terrain_geom: int
    obstacle_geoms: np.ndarray      # geom ids of solid obstacles
    vehicle_geoms: np.ndarray
    geom_material: np.ndarray       # per-geom material name index into ``material_names`` (-1 none)
    material_names: list[str]
    geom_kind: dict[int, str]       # obstacle geom id -> kind
    base_body: int
    hfield_offset: float            # z of hfield level 0
    hfield_range: float


def _rgba(cfg, name: str) -> str:
    return " ".join(f"{c:.3f}" for c in cfg.materials[name].rgb) + " 1"


def build_model(world: World) -> tuple[mujoco.MjModel, SceneInfo]:
    """Build and compile the MJCF for ``world`` (heightfield, obstacles, vehicle, lights, cameras)."""
    cfg = world.cfg
    L = world.L
    hmin, hmax = float(world.height.min()), float(world.height.max())
    zrange = max(hmax - hmin, 1e-3)
    n = world.n
    s = cfg.sensors
    max_w = max(s.rgb.width, s.thermal.width, 640)
    max_h = max(s.rgb.height, s.thermal.height, 480)
    geoms = []
    mat_names = [k for k, v in cfg.materials.items() if isinstance(v, DictConfig)]
    for i, o in enumerate(world.obstacles):
        if o.kind == "trunk":
            r, hh = o.size
            geoms.append(f'<geom name="obs{i}_trunk" type="cylinder" size="{r:.3f} {hh:.3f}" '
                         f'pos="{o.pos[0]:.3f} {o.pos[1]:.3f} {o.pos[2]:.3f}" rgba="{_rgba(cfg, "trunk")}" '
                         f'group="{G_OBSTACLE}"/>')
            tc = cfg.world.obstacles.trunks
            if tc.canopy:
                # Two overlapping crowns per tree, sized with the trunk: a closed canopy overhead.
                cr = tc.canopy_radius[0] + tc.canopy_radius[1] * r
                top = o.pos[2] + hh
                base = o.pos[2] - hh
                for j, (dx, dy, dz, f) in enumerate(((0, 0, -0.1, 1.0), (0.35, -0.25, -0.9, 0.75))):
                    # Crowns never hang below canopy_min_height: they are not solid, so they must not
                    # look like obstacles to the cameras or the LiDAR.
                    zc = max(top + dz * cr, base + tc.canopy_min_height + 0.55 * f * cr)
                    geoms.append(f'<geom name="can{i}x{j}_canopy" type="ellipsoid" '
                                 f'size="{f * cr:.2f} {f * cr:.2f} {0.55 * f * cr:.2f}" '
                                 f'pos="{o.pos[0] + dx * cr:.3f} {o.pos[1] + dy * cr:.3f} {zc:.3f}" '
                                 f'contype="0" conaffinity="0" rgba="{_rgba(cfg, "canopy")}" group="{G_CANOPY}"/>')
        elif o.kind in ("rock", "bush"):
            rx, ry, rz = o.size
            geoms.append(f'<geom name="obs{i}_{o.kind}" type="ellipsoid" size="{rx:.3f} {ry:.3f} {rz:.3f}" '
                         f'pos="{o.pos[0]:.3f} {o.pos[1]:.3f} {o.pos[2]:.3f}" euler="0 0 {o.yaw:.3f}" '
                         f'rgba="{_rgba(cfg, o.kind)}" group="{G_OBSTACLE}"/>')
        else:
            r, _ = o.size
            ft = " ".join(f"{v:.3f}" for v in o.fromto)
            geoms.append(f'<geom name="obs{i}_log" type="capsule" size="{r:.3f}" fromto="{ft}" '
                         f'rgba="{_rgba(cfg, "log")}" group="{G_OBSTACLE}"/>')
    sky = cfg.materials.sky.rgb
    fr = " ".join(map(str, cfg.physics.friction))
    xml = f"""<mujoco model="mammoth_offroad">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.physics.timestep}" integrator="{cfg.physics.integrator}"
          gravity="0 0 {cfg.physics.gravity}" iterations="{cfg.physics.solver_iterations}"/>
  <statistic extent="20" center="0 0 0"/>
  <visual>
    <global offwidth="{max_w}" offheight="{max_h}"/>
    <quality shadowsize="{cfg.lighting.shadowsize}" offsamples="{cfg.lighting.offsamples}"
             numslices="{cfg.lighting.numslices}" numstacks="{cfg.lighting.numstacks}"/>
    <map znear="0.0025" zfar="5"/>
    <headlight ambient="0.1 0.1 0.1" diffuse="0.1 0.1 0.1" specular="0 0 0"/>
  </visual>
  <asset>
    <hfield name="terrain" nrow="{n}" ncol="{n}" size="{L} {L} {zrange:.4f} {cfg.world.base_height}"/>
    <texture name="ground" type="2d" builtin="flat" width="{cfg.world.ground_texture}"
             height="{cfg.world.ground_texture}" rgb1="1 1 1"/>
    <material name="ground" texture="ground" texrepeat="1 1" texuniform="false" specular="0.05"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="{sky[0]} {sky[1]} {sky[2]}"
             rgb2="{0.9 * sky[0]:.3f} {0.9 * sky[1]:.3f} {sky[2]:.3f}" width="64" height="64"/>
  </asset>
  <default>
    <geom friction="{fr}" solref="0.01 1" solimp="0.95 0.99 0.001"/>
  </default>
  <worldbody>
    <light name="sun" directional="true" pos="0 0 30" dir="{' '.join(map(str, cfg.lighting.day.sun_dir))}"
           castshadow="false" diffuse="0.7 0.7 0.7"/>
    <geom name="terrain" type="hfield" hfield="terrain" pos="0 0 {hmin:.4f}" material="ground"
          group="{G_TERRAIN}"/>
    {''.join(geoms)}
    <camera name="top" pos="0 0 {2.45 * L:.2f}" xyaxes="1 0 0 0 1 0" fovy="45"/>
    {vehicle_xml(cfg)}
  </worldbody>
  <actuator>{actuator_xml(cfg)}</actuator>
  <sensor>
    <accelerometer name="acc" site="imu"/>
    <gyro name="gyro" site="imu"/>
    <velocimeter name="vel" site="imu"/>
  </sensor>
</mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    # Heightfield data and the ground texture are written after compilation (no files needed).
    model.hfield_data[:] = ((world.height - hmin) / zrange).astype(np.float32).ravel()
    _fill_ground_texture(model, world)

    tex_geom = model.geom("terrain").id
    names = [model.geom(i).name for i in range(model.ngeom)]
    obstacle = np.array([i for i, nm in enumerate(names) if nm.startswith("obs")], dtype=np.int64)
    vehicle = np.array([i for i, nm in enumerate(names) if nm in ("g_chassis", "g_mast")
                        or nm.startswith("g_wheel")], dtype=np.int64)
    gm = np.full(model.ngeom, -1, dtype=np.int64)
    kind = {}
    for i, nm in enumerate(names):
        if nm.startswith(("obs", "can")):
            k = nm.split("_")[-1]
            gm[i] = mat_names.index(k)
            if nm.startswith("obs"):
                kind[i] = k
        elif i in vehicle:
            gm[i] = mat_names.index("vehicle")
    info = SceneInfo(terrain_geom=tex_geom, obstacle_geoms=obstacle, vehicle_geoms=vehicle, geom_material=gm,
                     material_names=mat_names, geom_kind=kind, base_body=model.body("base").id,
                     hfield_offset=hmin, hfield_range=zrange)
    assert len(WHEELS) == 4
    return model, info


def _fill_ground_texture(model: mujoco.MjModel, world: World) -> None:
    """Paint the ground texture from the material map (texture row 0 is +y, column 0 is -x)."""
    cfg = world.cfg
    size = int(cfg.world.ground_texture)
    cols = np.array([cfg.materials[m].rgb for m in GROUND_MATERIALS], dtype=np.float32)
    img = cols[world.material]                      # [iy, ix, 3] with iy along +y
    img = cv2.resize(img, (size, size), interpolation=cv2.INTER_LINEAR)
    rng = np.random.default_rng(world.seed + 17)
    img *= 1.0 + cfg.materials.texture_noise * rng.standard_normal((size, size, 1)).astype(np.float32)
    # Shade by roughness so gravel patches look speckled.
    img = np.clip(img[::-1], 0, 1)
    tex = (img * 255).astype(np.uint8)
    tid = model.texture("ground").id
    adr = model.tex_adr[tid]
    nch = int(model.tex_nchannel[tid])
    if nch == 3:
        model.tex_data[adr:adr + size * size * 3] = tex.ravel()
    else:  # RGBA texture storage
        rgba = np.concatenate([tex, np.full((size, size, 1), 255, np.uint8)], axis=-1)
        model.tex_data[adr:adr + size * size * nch] = rgba[..., :nch].ravel()
