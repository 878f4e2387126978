"""Sky and sea: precomputed per episode, animated per frame.

The sky is a gradient by elevation with the sun's glow; the sea is a per-row base colour that
fades into the horizon haze with distance, plus moving waves (a seeded sum of three deep-water
wave trains, evaluated at half resolution on the water plane) and sun glint (bright crests near
the sun's specular column). Only the waves and the glint change per frame.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from sim_service.camera import PinholeCamera
from sim_service.world import Appearance, Pose

GRAVITY = 9.81
ZENITH_RGB = np.array([58.0, 108.0, 178.0])
HORIZON_RGB = np.array([196.0, 210.0, 224.0])
LOW_SUN_HORIZON_RGB = np.array([222.0, 206.0, 186.0])
SEA_NEAR_RGB = np.array([24.0, 62.0, 84.0])
#: Wave trains: (wavelength m, direction offset rad, relative amplitude).
WAVE_TRAINS = ((3.2, 0.0, 0.55), (1.8, 0.7, 0.6), (1.05, -0.6, 0.55), (0.62, 1.4, 0.45), (0.38, -1.2, 0.35))
#: Sky elevation (rad) over which the gradient reaches the zenith colour.
SKY_SCALE_RAD = 0.3
#: Angular radii (rad) of the sun's core glow and halo.
SUN_CORE_RAD, SUN_HALO_RAD = 0.035, 0.22


_SPRITES: dict[float, np.ndarray] = {}


def _sun_sprite(fx: float) -> np.ndarray:
    """Additive RGBA glow (A = 0) of the sun for focal length ``fx`` (pixels), cached."""
    if fx not in _SPRITES:
        radius = int(math.ceil(SUN_HALO_RAD * 2.2 * fx))
        yy, xx = np.mgrid[-radius : radius + 1, -radius : radius + 1]
        theta = np.hypot(xx, yy) / fx
        glow = 150 * np.exp(-((theta / SUN_CORE_RAD) ** 2)) + 45 * np.exp(-((theta / SUN_HALO_RAD) ** 2))
        glow[theta < 0.006] = 255
        tint = np.array([1.0, 0.96, 0.86])
        rgb = np.clip(glow[:, :, None] * tint, 0, 255)
        _SPRITES[fx] = np.concatenate([rgb, np.zeros_like(rgb[:, :, :1])], axis=2).astype(np.uint8)
    return _SPRITES[fx]


class SeaSky:
    """Background renderer for one camera and one episode's appearance."""

    def __init__(self, camera: PinholeCamera, appearance: Appearance) -> None:
        self.camera = camera
        self.appearance = appearance
        w, h = camera.width, camera.height
        self.sea_top = int(min(max(math.ceil(camera.horizon_v), 0), h))
        low_sun = math.exp(-max(appearance.sun_elevation_rad, 0.0) / 0.25)
        self.haze_rgb = (1 - low_sun) * HORIZON_RGB + low_sun * LOW_SUN_HORIZON_RGB
        rng = np.random.default_rng(appearance.wave_seed)

        # sky: gradient by elevation (same for every column: the camera has no roll)
        rows = np.arange(self.sea_top, dtype=float)
        elevation = np.maximum(camera.row_elevation(rows), 0.0)
        mix = (1 - np.exp(-elevation / SKY_SCALE_RAD))[:, None]
        sky = (1 - mix) * self.haze_rgb + mix * ZENITH_RGB
        # sea: near colour fading into the haze with distance, faint seeded streaks
        sea_rows = np.arange(self.sea_top, h, dtype=float)
        forward, lateral = camera.sea_row_geometry(sea_rows)
        transmission = np.exp(-appearance.haze_density_per_m * 1.4 * forward)[:, None]
        sea = transmission * SEA_NEAR_RGB + (1 - transmission) * self.haze_rgb
        sea *= 1 + 0.05 * rng.standard_normal((len(sea_rows), 1)) * (1 - transmission)
        self.sea_rgb = sea  # (rows, 3), also the reflections' water colour
        base = np.concatenate([sky, sea], axis=0)
        # RGBA: the renderer keeps the id mask in the fourth channel (0: sky and water)
        rgba = np.concatenate([np.clip(base, 0, 255), np.zeros((h, 1))], axis=1).astype(np.uint8)
        self.base = np.ascontiguousarray(np.broadcast_to(rgba[:, None, :], (h, w, 4)))
        self._no_id = np.zeros((h - self.sea_top, w), np.uint8)

        # waves on a half-resolution grid of the sea region
        self.grid_rows = np.arange(self.sea_top, h, 2, dtype=float) + 0.5
        self.grid_w = max(w // 2, 1)
        self.grid_x = camera.column_offsets(self.grid_w)
        self.forward, self.lateral = camera.sea_row_geometry(self.grid_rows)
        footprint = np.maximum(
            2 * self.forward**2 / (camera.fy * camera.config.mount_height_m), 2 * self.lateral / camera.fx
        )
        self.trains = []
        for wavelength, offset, weight in WAVE_TRAINS:
            k = 2 * math.pi / wavelength
            direction = appearance.wave_direction_rad + offset
            fade = np.clip(1 - 2.5 * footprint / wavelength, 0, 1) * np.exp(-self.forward / 90)
            self.trains.append(
                (
                    k * math.cos(direction),
                    k * math.sin(direction),
                    math.sqrt(GRAVITY * k),
                    rng.uniform(0, 2 * math.pi),
                    (weight * fade).astype(np.float32),
                )
            )
        self._forward32 = self.forward.astype(np.float32)
        self._lateral32 = self.lateral.astype(np.float32)
        self._x32 = self.grid_x.astype(np.float32)
        self.contrast = 5.0 + 60.0 * appearance.wave_amplitude_m
        sun_el = appearance.sun_elevation_rad
        grid_elev = camera.row_elevation(self.grid_rows - 0.5)
        self.glint_rows = np.exp(-(((grid_elev + sun_el) / (0.08 + 0.25 * sun_el)) ** 2)).astype(np.float32)
        self.glint_width = 0.1 + 0.12 * math.cos(sun_el)
        self._sun_sprite = _sun_sprite(camera.fx)

    # ------------------------------------------------------------------ sun
    def sun_direction(self) -> np.ndarray:
        """Unit vector towards the sun (east, north, up)."""
        az, el = self.appearance.sun_azimuth_rad, self.appearance.sun_elevation_rad
        return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])

    def _add_sun(self, frame: np.ndarray, pose: Pose) -> None:
        cam = self.camera.rotation(pose[2]) @ self.sun_direction()
        if cam[2] <= 0.05:
            return
        u = self.camera.cx + self.camera.fx * cam[0] / cam[2]
        v = self.camera.cy + self.camera.fy * cam[1] / cam[2]
        r = self._sun_sprite.shape[0] // 2
        x0, y0 = int(round(u)) - r, int(round(v)) - r
        fx0, fy0 = max(x0, 0), max(y0, 0)
        fx1, fy1 = min(x0 + 2 * r + 1, self.camera.width), min(y0 + 2 * r + 1, self.sea_top)
        if fx1 <= fx0 or fy1 <= fy0:
            return
        roi = frame[fy0:fy1, fx0:fx1]
        cv2.add(roi, self._sun_sprite[fy0 - y0 : fy1 - y0, fx0 - x0 : fx1 - x0], dst=roi)

    # ------------------------------------------------------------------ per frame
    def draw_base(self, frame: np.ndarray, pose: Pose) -> None:
        """Write sky (with the sun) and the still sea into ``frame`` (H, W, 4 uint8 RGBA, A = 0)."""
        np.copyto(frame, self.base)
        self._add_sun(frame, pose)

    def add_waves(self, frame: np.ndarray, pose: Pose, t: float) -> None:
        """Add moving waves and sun glint to the sea rows of ``frame`` (after reflections)."""
        if self.sea_top >= self.camera.height:
            return
        c, s = math.cos(pose[2]), math.sin(pose[2])
        wave = np.zeros((len(self.grid_rows), self.grid_w), np.float32)
        phase_grid = np.empty_like(wave)
        for kx, ky, omega, phase, weight in self.trains:
            k_forward, k_right = kx * c + ky * s, kx * s - ky * c
            a = kx * pose[0] + ky * pose[1] - omega * t + phase
            # phase of each grid point: a + forward * k_forward + lateral * x * k_right
            np.multiply(self._lateral32[:, None] * np.float32(k_right), self._x32[None, :], out=phase_grid)
            phase_grid += (np.float32(a) + self._forward32 * np.float32(k_forward))[:, None]
            np.sin(phase_grid, out=phase_grid)
            phase_grid *= weight[:, None]
            wave += phase_grid
        azimuth = pose[2] - np.arctan(self.grid_x)
        rel = (azimuth - self.appearance.sun_azimuth_rad + math.pi) % (2 * math.pi) - math.pi
        glint = (
            np.exp(-((rel / self.glint_width) ** 2)).astype(np.float32)[None, :] * self.glint_rows[:, None]
        )
        delta = self.contrast * wave + glint * (55.0 + 260.0 * np.maximum(wave - 0.45, 0.0))
        sea = frame[self.sea_top :]
        size = (sea.shape[1], sea.shape[0])
        # brighten and darken in 8 bits (saturating); the alpha (id) channel gets nothing
        for part, op in ((np.clip(delta, 0, 255), cv2.add), (np.clip(-delta, 0, 255), cv2.subtract)):
            full = cv2.resize(part.astype(np.uint8), size, interpolation=cv2.INTER_LINEAR)
            op(sea, cv2.merge([full, full, full, self._no_id]), dst=sea)

    def water_rgb(self, row: float) -> np.ndarray:
        """Still-sea colour at image row ``row`` (float RGB), for reflections."""
        i = int(min(max(row - self.sea_top, 0), len(self.sea_rgb) - 1))
        return self.sea_rgb[i]
