"""Day / night lighting for the RGB camera. Thermal and LiDAR never read the lights."""

from __future__ import annotations

import mujoco
import numpy as np
from omegaconf import DictConfig


class Lighting:
    """Sets the model's lights for day or night and post-processes night RGB with sensor noise.

    At night the sun and MuJoCo's headlight are nearly off, the sky texture is darkened, an optional
    vehicle headlamp (spot light on the chassis) is on, and the camera's auto gain amplifies shot and
    read noise."""

    def __init__(self, model: mujoco.MjModel, cfg: DictConfig, night: bool = False, seed: int = 0) -> None:
        self.model, self.cfg = model, cfg
        self.sun = model.light("sun").id
        self.lamp = model.light("headlamp").id
        self.sky = model.texture("sky").id
        adr, n = model.tex_adr[self.sky], model.tex_height[self.sky] * model.tex_width[self.sky] * model.tex_nchannel[self.sky]
        self._sky_day = model.tex_data[adr:adr + n].copy()
        self._sky_slice = slice(adr, adr + n)
        self._rng = np.random.default_rng(seed + 404)
        self.night = night
        self.apply()

    def set_night(self, night: bool, renderers: list[mujoco.Renderer] | None = None) -> None:
        """Switch day/night (also mid-run); re-uploads the sky texture to the given renderers."""
        self.night = bool(night)
        self.apply(renderers)

    def apply(self, renderers: list[mujoco.Renderer] | None = None) -> None:
        m = self.model
        lc = self.cfg.lighting.night if self.night else self.cfg.lighting.day
        d = np.asarray(lc.sun_dir, float)
        m.light_dir[self.sun] = d / np.linalg.norm(d)
        m.light_diffuse[self.sun] = lc.diffuse
        m.light_ambient[self.sun] = lc.ambient
        m.light_specular[self.sun] = lc.specular
        m.light_castshadow[self.sun] = bool(lc.castshadow)
        m.vis.headlight.diffuse[:] = lc.headlight
        m.vis.headlight.ambient[:] = lc.headlight * 0.5
        on = self.night and bool(self.cfg.lighting.night.vehicle_headlight)
        m.light_diffuse[self.lamp] = self.cfg.lighting.night.headlight_diffuse if on else 0.0
        sky = self._sky_day if not self.night else (self._sky_day.astype(np.float32) * 0.03).astype(np.uint8)
        m.tex_data[self._sky_slice] = sky
        for r in renderers or []:
            mujoco.mjr_uploadTexture(m, r._mjr_context, self.sky)  # skybox is unlit: swap its texture

    def process_rgb(self, img: np.ndarray) -> np.ndarray:
        """Night: auto-gain with shot + read noise on the dim render. Day: unchanged."""
        if not self.night:
            return img
        nc = self.cfg.lighting.night
        x = img.astype(np.float32) * float(nc.gain)
        x = x + self._rng.normal(0, 1, x.shape).astype(np.float32) * (float(nc.shot_noise) * np.sqrt(x + 1.0))
        x = x + self._rng.normal(0, float(nc.read_noise), x.shape[:2] + (1,)).astype(np.float32)
        return np.clip(x, 0, 255).astype(np.uint8)
