"""The Mitsuba 3 scene of the physical sensor, built from optics' geometry and masks.

Two Mitsuba scenes make up one rendered world, so that moving the sensor never rebuilds or
recompiles anything:

* the **rig scene**, in the sensor frame (origin at the centre of the photodiode array, x
  forward, y left, z up, photodiodes in the plane z = 0 looking down): the black housing
  top plate (the photodiode board), the mask plate with four windows, the optional baffles,
  the light shield and the optional chassis plate, as one black triangle mesh; the LED's
  emitting square as a second mesh;
* the **ground scene**, in the world frame: for an undulating terrain a height-field mesh
  (a planar ground is the plane z = 0, intersected in closed form).

The robot pose enters the kernels only as *opaque* Dr.Jit values (a rotation and a
translation from the sensor frame to the world frame), so every time step of a trajectory
replays the same compiled kernel; rays are carried between the two frames instead of moving
geometry.

The four films lie in the mask plane z = -f. They are not meshes: a ray's crossing of that
plane is found in closed form, the window it passes (film k = |x - p_k| <= W/2 on both axes)
decides which film, and the film's transmittance image multiplies the ray's radiance (see
``docs/scenes.md``, "Why the film model is correct"). The rest of the mask plane is the
opaque mask plate (or open space, ``Housing.mask_plate=False``).

Film transmittance: the optics mask image, ``Mask.image(geometry, n, supersample=s)``
(pixel means), piecewise constant per pixel; values lie in the fabrication range [t_min,
t_max], t_max being the clear film substrate's transmittance. Ground albedo: the texture at
its physical pixel size, bilinear between pixel centres, repeated beyond its edges, exactly
the placement of ``optics.textures.Texture``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from optics.geometry import SensorGeometry
from optics.illumination import led_face_axes
from optics.masks import Mask
from optics.textures import Texture

from .config import SceneConfig, SceneConfigError, Terrain
from .variant import set_variant


# ----------------------------------------------------------------------------- poses
@dataclass(frozen=True)
class Pose:
    """A robot pose: rotation centre (x, y) in the world, yaw, and height h of the mask
    plane's centre above the mean ground plane z = 0 (SI units)."""

    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0
    h_m: float = 0.06

    @classmethod
    def parse(cls, text: str) -> Pose:
        parts = [p for p in text.replace(" ", "").split(",") if p]
        if len(parts) != 4:
            raise SceneConfigError(f"--pose wants x,y,yaw,h (m, m, rad, m), got {text!r}")
        try:
            vals = [float(p) for p in parts]
        except ValueError as e:
            raise SceneConfigError(f"--pose wants four numbers x,y,yaw,h, got {text!r}") from e
        if not all(math.isfinite(v) for v in vals) or vals[3] <= 0:
            raise SceneConfigError(f"--pose needs finite values and h > 0, got {text!r}")
        return cls(*vals)


def world_from_sensor(
    pose: Pose, geometry: SensorGeometry, pitch_rad: float = 0.0, roll_rad: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """(R (3, 3), t (3,)) with p_world = R p_sensor + t.

    The mask plane's centre sits at (x + m cos yaw, y + m sin yaw, h), m the mount offset;
    the chassis turns it by R = Rz(yaw) Ry(pitch) Rx(roll) about that point (pitch > 0 puts
    the nose (+x) down, roll > 0 lifts the left side); the photodiode plane is f above it.
    """
    cy, sy = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    ry = np.array([[cp, 0, sp], [0, 1.0, 0], [-sp, 0, cp]])
    rx = np.array([[1.0, 0, 0], [0, cr, -sr], [0, sr, cr]])
    rot = rz @ ry @ rx
    m = geometry.mount_offset_m
    centre = np.array([pose.x_m + m * cy, pose.y_m + m * sy, pose.h_m])
    t = centre + rot @ np.array([0.0, 0.0, geometry.mask_distance_m])
    return rot, t


# ------------------------------------------------------------------------- meshes
def _quad(c, e1, e2):
    """Four corners of the rectangle centred at c spanned by half-axes e1, e2."""
    c, e1, e2 = (np.asarray(v, dtype=np.float64) for v in (c, e1, e2))
    return [c - e1 - e2, c + e1 - e2, c + e1 + e2, c - e1 + e2]


def _mesh(name: str, quads: list):
    """A Mitsuba mesh of black quads (two triangles each)."""
    import drjit as dr
    import mitsuba as mi

    verts = np.array([v for q in quads for v in q], dtype=np.float32)
    faces = []
    for i in range(len(quads)):
        b = 4 * i
        faces += [[b, b + 1, b + 2], [b, b + 2, b + 3]]
    faces = np.array(faces, dtype=np.uint32)
    mesh = mi.Mesh(name, len(verts), len(faces))
    p = mi.traverse(mesh)
    p["vertex_positions"] = mi.Float(verts.ravel())
    p["faces"] = mi.UInt32(faces.ravel())
    p.update()
    dr.eval()
    return mesh


def _plate_with_windows(half: float, z: float, windows: np.ndarray) -> list:
    """Quads tiling the square [-half, half]^2 at height z, minus rectangular windows.

    ``windows`` is (n, 4) of (x0, x1, y0, y1). The plane is cut along every window edge and
    each cell of that grid outside all windows becomes a quad.
    """
    xs = sorted({-half, half, *windows[:, 0], *windows[:, 1]})
    ys = sorted({-half, half, *windows[:, 2], *windows[:, 3]})
    quads = []
    for i in range(len(xs) - 1):
        for j in range(len(ys) - 1):
            cx, cy = 0.5 * (xs[i] + xs[i + 1]), 0.5 * (ys[j] + ys[j + 1])
            inside = (
                (windows[:, 0] < cx)
                & (cx < windows[:, 1])
                & (windows[:, 2] < cy)
                & (cy < windows[:, 3])
            )
            if inside.any():
                continue
            hx, hy = 0.5 * (xs[i + 1] - xs[i]), 0.5 * (ys[j + 1] - ys[j])
            quads.append(_quad((cx, cy, z), (hx, 0, 0), (0, hy, 0)))
    return quads


def rig_quads(geometry: SensorGeometry, config: SceneConfig) -> list:
    """All black quads of the rig in the sensor frame (housing, plate, baffles, shield, chassis)."""
    hs = config.housing
    f, w = geometry.mask_distance_m, geometry.mask_side_m
    half = 0.5 * hs.inner_side_m()
    need = 0.5 * (geometry.pitch_m + w)
    if half <= need:
        raise SceneConfigError(
            f"the housing (inner side {2 * half:.4g} m) must enclose the four films "
            f"(span {2 * need:.4g} m): increase shield_side_m / plate_side_m"
        )
    ztop = hs.top_clearance_m
    quads = [_quad((0, 0, ztop), (half, 0, 0), (0, half, 0))]  # photodiode board
    if hs.mask_plate:
        pxy = geometry.photodiode_xy_m
        win = np.stack(
            [pxy[:, 0] - w / 2, pxy[:, 0] + w / 2, pxy[:, 1] - w / 2, pxy[:, 1] + w / 2], 1
        )
        quads += _plate_with_windows(half, -f, win)
    if hs.baffles:
        zc, hz = 0.5 * (ztop - f), 0.5 * (ztop + f)
        quads.append(_quad((0, 0, zc), (0, half, 0), (0, 0, hz)))
        quads.append(_quad((0, 0, zc), (half, 0, 0), (0, 0, hz)))
    # side walls: the housing box (photodiode board to mask plate) or the longer shield
    depth = hs.shield_depth_m if hs.shield else f
    if hs.shield or hs.mask_plate:
        zc, hz = 0.5 * (ztop - depth), 0.5 * (ztop + depth)
        for s in (-1, 1):
            quads.append(_quad((s * half, 0, zc), (0, half, 0), (0, 0, hz)))
            quads.append(_quad((0, s * half, zc), (half, 0, 0), (0, 0, hz)))
    if hs.chassis_size_m is not None:
        lx, ly = hs.chassis_size_m
        quads.append(_quad((0, 0, hs.chassis_height_m), (lx / 2, 0, 0), (0, ly / 2, 0)))
    return quads


def led_frame(config: SceneConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(centre, unit normal, half-axis e1, half-axis e2) of the LED square, sensor frame."""
    led = config.led
    n = np.array(led.normal())
    e1, e2 = led_face_axes(n)
    h = 0.5 * led.size_m
    return np.array(led.position_m, dtype=np.float64), n, e1 * h, e2 * h


# --------------------------------------------------------------------- terrain
def height_field(terrain: Terrain, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Height z(x, y) of the undulating ground (zero mean, r.m.s. ``amplitude_m``), untapered.

    The field is ``optics.terrain.HeightField.gaussian`` (one definition for the renders and
    the simulator): spectral synthesis of 256 seeded cosines, in world coordinates, so the
    ground does not depend on the meshed region.
    """
    return terrain.height_field().height(x, y)


def terrain_mesh(terrain: Terrain, extent: tuple[float, float, float, float]):
    """Height-field mesh over ``extent`` (world frame), tapered to z = 0 at its border."""
    import drjit as dr
    import mitsuba as mi

    x0, x1, y0, y1 = extent
    cell = terrain.mesh_cell_m
    nx, ny = max(2, math.ceil((x1 - x0) / cell)), max(2, math.ceil((y1 - y0) / cell))
    if (nx + 1) * (ny + 1) > 6_000_000:
        raise SceneConfigError(
            f"undulating terrain mesh of {nx}x{ny} cells over {extent} is too large: "
            "raise Terrain.cell_m or render a shorter trajectory"
        )
    xs, ys = np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1)
    xx, yy = np.meshgrid(xs, ys, indexing="xy")
    z = terrain.height_field(extent).height(xx, yy)  # tapered to 0 at the border
    verts = np.stack([xx.ravel(), yy.ravel(), z.ravel()], 1).astype(np.float32)
    i = np.arange(nx)[None, :] + (nx + 1) * np.arange(ny)[:, None]
    a, b, c, d = i, i + 1, i + nx + 2, i + nx + 1
    faces = np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, d], -1)], 0).reshape(-1, 3)
    mesh = mi.Mesh("ground", len(verts), len(faces), has_vertex_normals=True)
    p = mi.traverse(mesh)
    p["vertex_positions"] = mi.Float(verts.ravel())
    p["faces"] = mi.UInt32(faces.astype(np.uint32).ravel())
    p.update()
    mesh.recompute_vertex_normals()
    dr.eval()
    return mesh


# ----------------------------------------------------------------------- scene
def _mask_summary(mask: Mask) -> dict:
    p = mask.to_params()
    d = {"kind": p.kind, "t_min": p.t_min, "t_max": p.t_max}
    if p.kind != "freeform":
        d.update(xi0=p.xi0, sigma=p.sigma, alpha=p.alpha)
    else:
        d["pixels_shape"] = list(p.pixels.shape)
    return d


def cdf_rows_cols(pmf: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row-marginal and column-conditional CDFs of (4, m, m) cell weights, float32.

    Returns (row_cdf (4, m), col_cdf (4, m, m), cell_pmf (4, m, m)), the pmf being the one the
    float32 CDFs actually sample (differences of the stored CDFs).
    """
    w = pmf.astype(np.float64)
    rows = w.sum(-1)
    row_cdf = np.cumsum(rows, -1) / rows.sum(-1, keepdims=True)
    row_cdf[:, -1] = 1.0
    col_cdf = np.cumsum(w, -1) / w.sum(-1, keepdims=True)
    col_cdf[..., -1] = 1.0
    row_cdf, col_cdf = row_cdf.astype(np.float32), col_cdf.astype(np.float32)
    rp = np.diff(row_cdf.astype(np.float64), prepend=0.0, axis=-1)
    cp = np.diff(col_cdf.astype(np.float64), prepend=0.0, axis=-1)
    return row_cdf, col_cdf, rp[..., None] * cp


class SensorScene:
    """The rendered world: the sensor rig (from optics' geometry and mask), lights, ground.

    Args:
        geometry: the sensor geometry (the single source of truth for every dimension).
        mask: an optics :class:`~optics.masks.Mask`; its image at
            ``config.mask_resolution`` pixels per side, pixel means of
            ``config.mask_supersample``^2 samples (:meth:`film_image`), is the films'
            transmittance. Or a
            (4, n, n) array of transmittances (row 0 at +y, column 0 at -x, seen from above).
        texture: the ground's albedo (an optics :class:`~optics.textures.Texture`).
        config: housing, lights, terrain, angular response (:class:`SceneConfig`).
        variant: Mitsuba variant (default: :func:`scenes.variant.default_variant`).
        terrain_extent_m: world region (x0, x1, y0, y1) to mesh an undulating ground over
            when ``config.terrain.extent_m`` is None.
    """

    def __init__(
        self,
        geometry: SensorGeometry,
        mask: Mask | np.ndarray,
        texture: Texture,
        config: SceneConfig | None = None,
        *,
        variant: str | None = None,
        terrain_extent_m: tuple[float, float, float, float] | None = None,
    ):
        self.variant = set_variant(variant)
        import mitsuba as mi

        self.geometry = geometry
        self.config = config or SceneConfig()
        self.texture = texture
        self.mask = mask if isinstance(mask, Mask) else None
        quads = rig_quads(geometry, self.config)
        self.rig_scene = mi.load_dict({"type": "scene", "rig": _mesh("rig", quads)}, optimize=False)
        self.led_scene = None
        if self.config.led.on:
            c, _n, e1, e2 = led_frame(self.config)
            self.led_scene = mi.load_dict(
                {"type": "scene", "led": _mesh("led", [_quad(c, e1, e2)])}, optimize=False
            )
        self.ground_scene = None
        self.terrain_extent_m = None
        if self.config.terrain.kind == "undulating":
            ext = self.config.terrain.extent_m or terrain_extent_m
            if ext is None:
                ext = (-0.3, 0.3, -0.3, 0.3)
            self.terrain_extent_m = tuple(float(v) for v in ext)
            self.ground_scene = mi.load_dict(
                {
                    "type": "scene",
                    "ground": terrain_mesh(self.config.terrain, self.terrain_extent_m),
                },
                optimize=False,
            )
        self.set_texture(texture)
        image = self._mask_image(mask)
        self._build_importance(image)
        self.set_mask_image(image)

    # ---------------------------------------------------------------- masks
    def film_image(self, mask: Mask) -> torch.Tensor:
        """(4, n, n) film transmittance of an optics Mask as this scene prints it: pixel
        means of ``config.mask_supersample``^2 point samples, ``config.mask_resolution``
        pixels per side (differentiable in the mask's parameters)."""
        c = self.config
        return mask.image(self.geometry, c.mask_resolution, supersample=c.mask_supersample)

    def _mask_image(self, mask) -> np.ndarray:
        if isinstance(mask, Mask):
            with torch.no_grad():
                return self.film_image(mask).cpu().numpy().astype(np.float64)
        img = np.asarray(mask, dtype=np.float64)
        if img.ndim != 3 or img.shape[0] != 4 or img.shape[1] != img.shape[2]:
            raise SceneConfigError(f"a mask image must have shape (4, n, n), got {img.shape}")
        if not np.all(np.isfinite(img)) or img.min() < 0 or img.max() > 1:
            raise SceneConfigError("mask transmittances must be finite and within [0, 1]")
        return img

    @property
    def mask_resolution(self) -> int:
        return self._mask_n

    def set_mask(self, mask: Mask) -> None:
        """Replace the films' transmittance with ``mask``'s image (same resolution).

        The film-sampling density stays the one built at construction, so renders before
        and after use the same rays for the same seed (finite differences are then smooth).
        """
        self.mask = mask
        self.set_mask_image(self._mask_image(mask))

    def set_mask_image(self, image: np.ndarray) -> None:
        """Set the (4, n, n) film transmittance directly (row 0 at +y, col 0 at -x)."""
        import mitsuba as mi

        img = self._mask_image(image)
        self._mask_n = img.shape[-1]
        self.mask_image = img
        self.film_texels = mi.Float(img.astype(np.float32).ravel())

    def _build_importance(self, image: np.ndarray) -> None:
        """Film-sampling density: cells of the initial mask image, floored (fixed hereafter).

        Sets ``importance_cells`` (m, cells per film side), ``importance_pmf`` ((4, m, m)
        numpy) and what the renderer samples (:func:`scenes.render.cdf_segment`), as flat
        Dr.Jit arrays: ``importance_row_cdf`` (4 m), ``importance_col_cdf`` and
        ``importance_cell_pmf`` (4 m m each), row-major per film (:func:`cdf_rows_cols`).
        """
        import mitsuba as mi

        n = image.shape[-1]
        m = min(n, 128)
        idx = np.floor((np.arange(m) + 0.5) * n / m).astype(int)
        w = image[:, idx][:, :, idx]
        peak = max(float(w.max()), 1e-12)
        w = np.maximum(w, self.config.importance_floor * peak)
        row_cdf, col_cdf, pmf = cdf_rows_cols(w)
        self.importance_cells = m
        self.importance_pmf = pmf
        self.importance_row_cdf = mi.Float(row_cdf.ravel())
        self.importance_col_cdf = mi.Float(col_cdf.ravel())
        self.importance_cell_pmf = mi.Float(pmf.astype(np.float32).ravel())

    # -------------------------------------------------------------- texture
    def set_texture(self, texture: Texture) -> None:
        """Replace the ground's albedo texture (no recompilation for the same shape)."""
        import mitsuba as mi

        self.texture = texture
        img = np.asarray(texture.image, dtype=np.float32)
        self.albedo_texels = mi.Float(img.ravel())
        self.texture_shape = img.shape

    def texel_grid(self) -> dict:
        """Where the ground texels lie: pitch, world position of texel [0, 0], orientation."""
        h, w = self.texture_shape
        ps = float(self.texture.pixel_size_m)
        return {
            "pixel_size_m": ps,
            "shape": (int(h), int(w)),
            "origin_xy_m": ((0.5 - w / 2) * ps, (h / 2 - 0.5) * ps),
            "period_m": (w * ps, h * ps),
            "orientation": "row 0 at +y (rows towards -y), column 0 at -x (columns towards +x)",
        }

    # ----------------------------------------------------------------- misc
    def pose_transform(self, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        return world_from_sensor(pose, self.geometry, self.config.pitch_rad, self.config.roll_rad)

    def describe(self) -> dict:
        """Plain description (TOML-ready) of the scene."""
        return {
            "variant": self.variant,
            "geometry": self.geometry.to_dict(),
            "scene": self.config.to_dict(),
            "mask": None if self.mask is None else _mask_summary(self.mask),
            "texture": {
                "name": self.texture.name,
                "pixel_size_m": float(self.texture.pixel_size_m),
                "shape": list(self.texture_shape),
            },
            "terrain_extent_m": None
            if self.terrain_extent_m is None
            else list(self.terrain_extent_m),
        }
