"""Rendered calibration data with a content-addressed, atomically written cache.

Every render is described by a plain payload (what it is, the geometry, the scene options,
the mask, the texture's content hash, the pose, samples, seed); its SHA-256 names an NPZ
under the cache folder. A second calibration with other fit settings finds every render
there and renders nothing; changing anything that changes the picture changes the key.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.io import save_npz_atomic
from optics.geometry import SensorGeometry
from optics.masks import Mask, MaskParams
from optics.textures import Texture

from ..config import Daylight, Housing, Led, SceneConfig, Terrain

CACHE_VERSION = "mvio-calibrate-render-1"
LIGHTS = ("ambient", "led", "daylight")
AMBIENT_W_M2 = 100.0
SKY_W_M2 = 100.0


def light_config(
    light: str,
    *,
    baffles: bool = False,
    angular_exponent: float = 1.0,
    terrain: Terrain | None = None,
    pitch_rad: float = 0.0,
    roll_rad: float = 0.0,
) -> SceneConfig:
    """The scene for one light: ``ambient`` (the simulator's idealisation: unshadowed uniform
    light, baffles, no shield), ``led`` or ``daylight`` (the default housing with its shield,
    baffles optional)."""
    kw = dict(
        angular_exponent=angular_exponent,
        terrain=terrain or Terrain(),
        pitch_rad=pitch_rad,
        roll_rad=roll_rad,
    )
    if light == "ambient":
        return SceneConfig(
            housing=Housing(shield=False, baffles=True),
            daylight=Daylight(on=False),
            ambient_irradiance_w_m2=AMBIENT_W_M2,
            **kw,
        )
    if light == "led":
        return SceneConfig(
            housing=Housing(baffles=baffles), led=Led(on=True), daylight=Daylight(on=False), **kw
        )
    if light == "daylight":
        return SceneConfig(
            housing=Housing(baffles=baffles),
            daylight=Daylight(on=True, irradiance_w_m2=SKY_W_M2),
            **kw,
        )
    raise ValueError(f"light must be one of {LIGHTS}, got {light!r}")


def texture_id(texture: Texture) -> dict:
    h = hashlib.sha256(np.ascontiguousarray(texture.image, dtype=np.float32).tobytes())
    return {
        "name": texture.name,
        "pixel_size_m": float(texture.pixel_size_m),
        "shape": list(texture.shape),
        "sha256": h.hexdigest(),
    }


def _plain(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, tuple):
        return list(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not serialisable: {type(o).__name__}")


@dataclass
class RenderCache:
    """NPZ files named by the SHA-256 of their payload, under ``root``."""

    root: Path
    hits: int = 0
    misses: int = 0
    seconds: float = 0.0
    log: list = field(default_factory=list)

    def __post_init__(self):
        self.root = Path(self.root)
        self.root.mkdir(parents=True, exist_ok=True)

    @staticmethod
    def key(payload: dict) -> str:
        text = json.dumps({"v": CACHE_VERSION, **payload}, sort_keys=True, default=_plain)
        return hashlib.sha256(text.encode()).hexdigest()

    def get(self, payload: dict, compute) -> dict[str, np.ndarray]:
        import time

        k = self.key(payload)
        path = self.root / k[:2] / f"{k}.npz"
        if path.exists():
            try:
                with np.load(path, allow_pickle=False) as z:
                    out = {n: z[n] for n in z.files}
                self.hits += 1
                return out
            except (OSError, ValueError):
                path.unlink(missing_ok=True)  # a damaged entry: render again
        t0 = time.perf_counter()
        out = {n: np.asarray(v) for n, v in compute().items()}
        self.seconds += time.perf_counter() - t0
        save_npz_atomic(path, **out)
        self.misses += 1
        self.log.append(payload.get("kind", "?"))
        return out


class Renderer:
    """Renders (through the cache) for one sensor geometry and mask."""

    def __init__(
        self,
        geometry: SensorGeometry,
        mask_params: MaskParams,
        cache: RenderCache,
        variant: str | None = None,
    ):
        self.geometry = geometry
        self.mask_params = mask_params
        self.cache = cache
        self.variant = variant
        self._scenes: dict = {}

    def _scene(self, cfg: SceneConfig, texture: Texture, extent=None):
        from ..scene import SensorScene

        key = (json.dumps(cfg.to_dict(), sort_keys=True, default=_plain), texture.shape, extent)
        sc = self._scenes.get(key)
        if sc is None:
            if len(self._scenes) > 6:  # keep memory bounded
                self._scenes.pop(next(iter(self._scenes)))
            sc = SensorScene(
                self.geometry,
                Mask(self.mask_params),
                texture,
                cfg,
                variant=self.variant,
                terrain_extent_m=extent,
            )
            self._scenes[key] = sc
        elif sc.texture is not texture:
            sc.set_texture(texture)
        return sc

    def _payload(self, kind: str, cfg: SceneConfig, texture: Texture, **kw) -> dict:
        p = self.mask_params
        from ..render import ESTIMATOR_VERSION

        return {
            "kind": kind,
            "estimator": ESTIMATOR_VERSION,
            "geometry": self.geometry.to_dict(),
            "scene": cfg.to_dict(),
            "mask": {
                "kind": p.kind,
                "xi0": p.xi0,
                "sigma": p.sigma,
                "alpha": p.alpha,
                "t_min": p.t_min,
                "t_max": p.t_max,
            },
            "texture": texture_id(texture),
            **kw,
        }

    def kernel(self, cfg, texture, pose, detector: int, spp: int, seed: int, window) -> dict:
        """Response kernel of one detector on a texel window: ``K`` (nr, nc), ``irradiance``."""
        from ..render import response_kernel
        from ..scene import Pose

        def go():
            sc = self._scene(cfg, texture)
            k, meta = response_kernel(sc, Pose(*pose), detector, spp, seed)
            return {"K": window.take(k).astype(np.float32), "irradiance": meta["irradiance"]}

        payload = self._payload(
            "kernel",
            cfg,
            texture,
            pose=list(pose),
            detector=detector,
            spp=spp,
            seed=seed,
            rows=[int(window.rows[0]), int(window.rows[-1])],
            cols=[int(window.cols[0]), int(window.cols[-1])],
        )
        return self.cache.get(payload, go)

    def measure(self, cfg, texture, pose, spp: int, seed: int, extent=None) -> dict:
        from ..render import measure
        from ..scene import Pose

        def go():
            m = measure(self._scene(cfg, texture, extent), Pose(*pose), spp, seed)
            return {"irradiance": m.irradiance, "stderr": m.stderr, "by_film": m.by_film}

        payload = self._payload(
            "measure", cfg, texture, pose=list(pose), spp=spp, seed=seed, extent=extent
        )
        return self.cache.get(payload, go)

    def trajectory(self, cfg, texture, traj, spp: int, seed: int) -> dict:
        from ..render import render_trajectory

        def go():
            ts = render_trajectory(self._scene(cfg, texture), traj, spp, seed, rate_hz=None)
            return {"t": ts.t_s, "irradiance": ts.irradiance, "stderr": ts.stderr}

        poses = np.round(traj.poses, 12)
        digest = hashlib.sha256(poses.tobytes()).hexdigest()
        payload = self._payload("trajectory", cfg, texture, poses=digest, spp=spp, seed=seed)
        return self.cache.get(payload, go)

    def differential(self, cfg, texture, pose, spp: int, seed: int) -> dict:
        """s_cos, s_sin with standard errors, rendered directly
        (:func:`scenes.differential.measure_differential`), and the four detectors."""
        from ..differential import measure_differential
        from ..scene import Pose

        def go():
            m = measure_differential(self._scene(cfg, texture), Pose(*pose), spp, seed)
            return {
                "s_cos": m.s_cos,
                "s_sin": m.s_sin,
                "s_cos_stderr": m.s_cos_stderr,
                "s_sin_stderr": m.s_sin_stderr,
                "irradiance": m.irradiance,
                "stderr": m.stderr,
            }

        payload = self._payload("differential", cfg, texture, pose=list(pose), spp=spp, seed=seed)
        return self.cache.get(payload, go)

    def differential_trajectory(self, cfg, texture, traj, spp: int, seed: int) -> dict:
        """:func:`scenes.differential.render_differential_trajectory` at the trajectory's own
        steps: ``t`` and s_cos, s_sin with their standard errors (T,)."""
        from ..differential import render_differential_trajectory

        def go():
            ts = render_differential_trajectory(
                self._scene(cfg, texture), traj, spp, seed, rate_hz=None
            )
            return {
                "t": ts.t_s,
                "s_cos": ts.s_cos,
                "s_sin": ts.s_sin,
                "s_cos_stderr": ts.s_cos_stderr,
                "s_sin_stderr": ts.s_sin_stderr,
            }

        poses = np.round(traj.poses, 12)
        digest = hashlib.sha256(poses.tobytes()).hexdigest()
        payload = self._payload(
            "differential_trajectory", cfg, texture, poses=digest, spp=spp, seed=seed
        )
        return self.cache.get(payload, go)

    def gradients(self, cfg, texture, pose, spp: int, seed: int, passes: int) -> dict:
        from ..render import mask_parameter_gradients
        from ..scene import Pose

        def go():
            r = mask_parameter_gradients(self._scene(cfg, texture), Pose(*pose), spp, seed, passes)
            out = {"irradiance": r["irradiance"]}
            for n in ("xi0", "sigma", "alpha"):
                out[f"grad_{n}"] = r["grad"][n]
                out[f"grad_stderr_{n}"] = r["grad_stderr"][n]
            return out

        payload = self._payload(
            "gradients", cfg, texture, pose=list(pose), spp=spp, seed=seed, passes=passes
        )
        return self.cache.get(payload, go)


def relative_stderr(m: dict) -> float:
    e = np.asarray(m["irradiance"])
    return float(
        np.sqrt(np.mean(np.asarray(m["stderr"]) ** 2)) / max(np.sqrt(np.mean(e**2)), 1e-30)
    )


def texel_count_ok(texture: Texture, radius_m: float) -> bool:
    return min(texture.shape) * texture.pixel_size_m > 2 * radius_m + 4 * texture.pixel_size_m


def hypot(*a) -> float:
    return math.sqrt(sum(x * x for x in a))
