"""A renderable scene in world space: triangle meshes, materials and lights (pxr-free).

:mod:`usd_shexp.usd.scene.scene_reader` builds a :class:`Scene` from a USD stage;
:class:`usd_shexp.capture.raycast.CaptureRenderer` renders cube-map captures of it.
Everything is in the stage frame (world space of the stage, stage units) and
radiance is linear ``lin_rec709_scene``.

Light quantities follow UsdLux ("Quantities and Units" in the LightAPI doc):

* emission ``L = intensity * 2^exposure * color`` (times the colour-temperature
  tint when enabled) -- :func:`light_emission`;
* area lights (sphere, rect, disk) with ``normalize`` divide ``L`` by their
  world-space surface area -- :func:`area_light_radiance`;
* a distant light of angular diameter ``angle`` has half-angle
  ``theta_max = clamp(angle/2, 0, pi)`` and ``sizeFactor = pi sin^2(theta_max)``
  (``(2 - sin^2 theta_max) pi`` past pi/2).  Its disc radiance is
  ``L / sizeFactor`` with ``normalize`` and ``L`` without, so the illuminance
  it delivers at normal incidence is ``E_n = L`` with normalize and
  ``L sizeFactor`` without.  ``angle = 0`` (a delta light) has ``E_n = L``
  either way -- :func:`distant_light_illuminance`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

class SceneInputError(ValueError):
    """Bad scene input (missing file, unsupported format, broken geometry); the message names the prim/file."""


class SceneWarning(UserWarning):
    """A problem in the stage that the scene reader worked around (the message says how)."""


#: Diffuse albedo of prims with no bound (or an unsupported) material: 18 % grey.
DEFAULT_ALBEDO = (0.18, 0.18, 0.18)


def light_emission(intensity: float, exposure: float, color, tint=(1.0, 1.0, 1.0)) -> np.ndarray:
    """UsdLux emission ``intensity * 2^exposure * color * tint``, ``(3,)`` float64."""
    return float(intensity) * 2.0 ** float(exposure) * np.asarray(color, np.float64) * np.asarray(tint, np.float64)


def area_light_radiance(emission, normalize: bool, area: float) -> np.ndarray:
    """Radiance ``(3,)`` of an area light: ``emission / area`` when ``normalize``, else ``emission``."""
    e = np.asarray(emission, np.float64)
    if not normalize:
        return e
    if not area > 0:
        raise ValueError(f"a normalized area light needs a positive world-space area, got {area}")
    return e / area


def distant_size_factor(angle_deg: float) -> float:
    """UsdLux ``sizeFactor`` of a distant light of angular diameter ``angle_deg`` (see module doc)."""
    theta = float(np.clip(np.radians(angle_deg) / 2.0, 0.0, np.pi))
    if theta == 0.0:
        return 1.0
    s2 = np.sin(theta) ** 2
    return float(np.pi * s2) if theta <= np.pi / 2 else float(np.pi * (2.0 - s2))


def distant_light_illuminance(emission, normalize: bool, angle_deg: float) -> np.ndarray:
    """Illuminance at normal incidence ``E_n`` ``(3,)`` of a UsdLux DistantLight (module doc)."""
    e = np.asarray(emission, np.float64)
    if normalize or float(angle_deg) <= 0.0:
        return e
    return e * distant_size_factor(angle_deg)


@dataclass
class Material:
    """A Lambertian reading of UsdPreviewSurface.

    ``diffuse``: albedo ``(3,)`` used where there is no texture.  ``texture``:
    ``(H, W, 3)`` float32 linear albedo (row 0 is the top of the image, i.e.
    ``t = 1``), multiplied by ``texture_scale`` and offset by ``texture_bias``
    as UsdUVTexture's ``scale``/``bias``; ``wrap`` = (wrapS, wrapT), each
    ``'repeat' | 'clamp' | 'mirror' | 'black'``.  ``emissive``: emitted
    radiance ``(3,)``.  ``name``: the material prim path (for messages).
    """

    name: str
    diffuse: np.ndarray = field(default_factory=lambda: np.array(DEFAULT_ALBEDO))
    emissive: np.ndarray = field(default_factory=lambda: np.zeros(3))
    texture: np.ndarray | None = None
    texture_scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    texture_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    wrap: tuple[str, str] = ("repeat", "repeat")

    def __post_init__(self):
        self.diffuse = np.asarray(self.diffuse, np.float64).reshape(3)
        self.emissive = np.asarray(self.emissive, np.float64).reshape(3)
        self.texture_scale = np.asarray(self.texture_scale, np.float64).reshape(3)
        self.texture_bias = np.asarray(self.texture_bias, np.float64).reshape(3)
        if self.texture is not None:
            self.texture = np.ascontiguousarray(self.texture, np.float32)
            if self.texture.ndim != 3 or self.texture.shape[2] != 3:
                raise ValueError(f"{self.name}: a texture is (H, W, 3); got {self.texture.shape}")


@dataclass
class Mesh:
    """World-space triangles of one prim.

    ``vertices`` ``(V, 3)`` float64, ``faces`` ``(F, 3)`` int64, ``material``
    ``(F,)`` int32 indices into :attr:`Scene.materials`, ``st`` face-varying
    texture coordinates ``(F, 3, 2)`` float32 or None.  Faces are wound
    right-handed: the front is the side the normal ``(b - a) x (c - a)``
    points to.  Surfaces are shaded two-sided; ``double_sided`` (UsdGeom's
    ``doubleSided``) makes the back front-facing too, which probe placement
    reads (:mod:`usd_shexp.capture.placement`).
    """

    path: str
    vertices: np.ndarray
    faces: np.ndarray
    material: np.ndarray
    st: np.ndarray | None = None
    double_sided: bool = False

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, np.float64).reshape(-1, 3)
        self.faces = np.ascontiguousarray(self.faces, np.int64).reshape(-1, 3)
        self.material = np.broadcast_to(np.asarray(self.material, np.int32), (len(self.faces),)).copy()
        self.double_sided = bool(self.double_sided)
        if self.st is not None:
            self.st = np.ascontiguousarray(self.st, np.float32).reshape(len(self.faces), 3, 2)


@dataclass
class DomeLight:
    """Distant environment: radiance along world direction ``w`` is
    ``scale * environment.lookup(normalize(world_to_texture @ w))``.

    ``visible``: what a probe sees of the dome directly when its peak was
    separated as a light (``bake --separate-lights``; the residual of
    :func:`usd_shexp.fitting.light_separation.separate_peak`, same frame); None: the
    ``environment`` itself.  Surfaces are lit by the full ``environment`` either way.
    """

    path: str
    environment: object  # usd_shexp.envmap.environment.Environment
    world_to_texture: np.ndarray = field(default_factory=lambda: np.eye(3))
    scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    visible: object | None = None

    def __post_init__(self):
        self.world_to_texture = np.asarray(self.world_to_texture, np.float64).reshape(3, 3)
        self.scale = np.asarray(self.scale, np.float64).reshape(3)

    def radiance(self, dirs: np.ndarray, lod: float = 0.0) -> np.ndarray:
        """Radiance ``(N, 3)`` along world directions ``(N, 3)``, from mip level ``lod``."""
        d = np.asarray(dirs, np.float64) @ self.world_to_texture.T
        d /= np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-300)
        return self.environment.lookup(d, lod) * self.scale

    def visible_radiance(self, dirs: np.ndarray) -> np.ndarray:
        """Radiance ``(N, 3)`` a probe sees directly along world ``dirs`` (``visible``, else the environment)."""
        if self.visible is None:
            return self.radiance(dirs)
        d = np.asarray(dirs, np.float64) @ self.world_to_texture.T
        d /= np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-300)
        return self.visible.lookup(d) * self.scale


@dataclass
class DistantLight:
    """Light arriving from direction ``to_light`` (unit, world; the light's +Z).

    ``illuminance``: ``E_n`` at normal incidence ``(3,)``; ``angle``: angular
    diameter in degrees (see the module doc for the UsdLux semantics).
    ``in_captures``: False when the light is separated (``bake
    --separate-lights``): it still lights surfaces, but probes do not see its disc.
    """

    path: str
    to_light: np.ndarray
    illuminance: np.ndarray
    angle: float = 0.53
    in_captures: bool = True

    def __post_init__(self):
        d = np.asarray(self.to_light, np.float64).reshape(3)
        self.to_light = d / np.linalg.norm(d)
        self.illuminance = np.asarray(self.illuminance, np.float64).reshape(3)

    @property
    def half_angle(self) -> float:
        return float(np.clip(np.radians(self.angle) / 2.0, 0.0, np.pi))

    @property
    def disc_radiance(self) -> np.ndarray:
        """Radiance of the visible disc, ``E_n / sizeFactor``."""
        return self.illuminance / distant_size_factor(self.angle)


@dataclass
class SphereLight:
    """An emitting sphere of world ``center`` ``(3,)`` and ``radius``, radiance ``(3,)``."""

    path: str
    center: np.ndarray
    radius: float
    radiance: np.ndarray

    def __post_init__(self):
        self.center = np.asarray(self.center, np.float64).reshape(3)
        self.radiance = np.asarray(self.radiance, np.float64).reshape(3)


@dataclass
class PlanarLight:
    """A one-sided emitter in its local XY plane, emitting along local -Z.

    ``local_to_world`` ``(4, 4)`` in column-vector convention (``p_world = M @ [p, 1]``);
    ``radiance`` ``(3,)``.  Subclasses define the shape.
    """

    path: str
    local_to_world: np.ndarray
    radiance: np.ndarray

    def __post_init__(self):
        self.local_to_world = np.asarray(self.local_to_world, np.float64).reshape(4, 4)
        self.radiance = np.asarray(self.radiance, np.float64).reshape(3)

    @property
    def local_area(self) -> float:
        raise NotImplementedError

    @property
    def area(self) -> float:
        """World-space area: local area times the transform's XY area scale."""
        m = self.local_to_world
        return float(np.linalg.norm(np.cross(m[:3, 0], m[:3, 1]))) * self.local_area

    @property
    def emit_normal(self) -> np.ndarray:
        """Unit world direction of emission (the transformed local -Z side)."""
        m = self.local_to_world
        n = np.cross(m[:3, 0], m[:3, 1])
        return -n / np.linalg.norm(n)

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """True where local-plane points ``(x, y)`` lie on the shape."""
        raise NotImplementedError

    def local_points(self, u: np.ndarray) -> np.ndarray:
        """Area-uniform local points ``(N, 2)`` for unit-square samples ``u`` ``(N, 2)``."""
        raise NotImplementedError


@dataclass
class RectLight(PlanarLight):
    """The rectangle ``|x| <= width/2, |y| <= height/2`` (UsdLux RectLight)."""

    width: float = 1.0
    height: float = 1.0

    @property
    def local_area(self) -> float:
        return float(self.width * self.height)

    def contains(self, x, y):
        return (np.abs(x) <= self.width / 2) & (np.abs(y) <= self.height / 2)

    def local_points(self, u):
        return np.stack([(u[:, 0] - 0.5) * self.width, (u[:, 1] - 0.5) * self.height], -1)


@dataclass
class DiskLight(PlanarLight):
    """The disk ``x^2 + y^2 <= radius^2`` (UsdLux DiskLight)."""

    radius: float = 0.5

    @property
    def local_area(self) -> float:
        return float(np.pi * self.radius**2)

    def contains(self, x, y):
        return x * x + y * y <= self.radius**2

    def local_points(self, u):
        r, phi = self.radius * np.sqrt(u[:, 0]), 2 * np.pi * u[:, 1]
        return np.stack([r * np.cos(phi), r * np.sin(phi)], -1)


@dataclass
class Scene:
    """Meshes, materials (index 0 is the default grey) and lights, all in world space."""

    meshes: list[Mesh] = field(default_factory=list)
    materials: list[Material] = field(default_factory=lambda: [Material("<default>")])
    domes: list[DomeLight] = field(default_factory=list)
    distant_lights: list[DistantLight] = field(default_factory=list)
    sphere_lights: list[SphereLight] = field(default_factory=list)
    rect_lights: list[RectLight] = field(default_factory=list)
    disk_lights: list[DiskLight] = field(default_factory=list)

    @property
    def planar_lights(self) -> list[PlanarLight]:
        return [*self.rect_lights, *self.disk_lights]

    @property
    def triangle_count(self) -> int:
        return int(sum(len(m.faces) for m in self.meshes))

    def bounds(self) -> np.ndarray:
        """``(2, 3)`` min/max corner of all mesh vertices (zeros when there are none)."""
        if not self.meshes or not any(len(m.vertices) for m in self.meshes):
            return np.zeros((2, 3))
        v = np.concatenate([m.vertices for m in self.meshes if len(m.vertices)])
        return np.stack([v.min(0), v.max(0)])

    def content_hash(self) -> str:
        """sha256 hex digest of every array and parameter (for incremental rebakes)."""
        h = hashlib.sha256()

        def put(x):
            if x is None:
                h.update(b"\0none")
            elif isinstance(x, np.ndarray):
                a = np.ascontiguousarray(x)
                h.update(f"{a.dtype.str}{a.shape}".encode())
                h.update(a.tobytes())
            else:
                h.update(repr(x).encode())

        for m in self.meshes:
            for x in ("mesh", m.path, m.vertices, m.faces, m.material, m.st, bool(m.double_sided)):
                put(x)
        for m in self.materials:
            for x in ("mat", m.name, m.diffuse, m.emissive, m.texture, m.texture_scale, m.texture_bias, m.wrap):
                put(x)
        for d in self.domes:
            env = d.environment
            for x in ("dome", d.path, env.layout, env.data, d.world_to_texture, d.scale):
                put(x)
            if d.visible is not None:  # separated peak (hashes of unseparated scenes unchanged)
                put(d.visible.data)
        for d in self.distant_lights:
            for x in ("distant", d.path, d.to_light, d.illuminance, float(d.angle)):
                put(x)
            if not d.in_captures:
                put("separated")
        for s in self.sphere_lights:
            for x in ("sphere", s.path, s.center, float(s.radius), s.radiance):
                put(x)
        for r in self.planar_lights:
            for x in (type(r).__name__, r.path, r.local_to_world, r.radiance, r.local_area, r.contains(0.49, 0.49)):
                put(x)
        return h.hexdigest()
