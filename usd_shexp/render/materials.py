"""The specular inputs of a frame's materials: GGX alpha and Schlick F0 per scene material (pxr-free).

From UsdPreviewSurface's inputs (read by :func:`usd_shexp.usd.scene.material_reader.specular_inputs`):

* ``alpha = roughness^2`` (perceptual roughness squared), clamped into the
  probes' fitted range (SHE clamps there; split-sum and the reference use
  the same clamped alpha so that all three shade the same material);
* metallic workflow: ``F0 = lerp(((1 - ior) / (1 + ior))^2, diffuseColor, metallic)``
  (``ior`` 1.5: 0.04); specular workflow (``useSpecularWorkflow`` 1):
  ``F0 = specularColor``.

The table is ``(M, 4)`` float32 ``(F0 r, g, b, alpha)``, row = scene material
index (row 0: the default grey, a dielectric of roughness 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Specular:
    """One material's UsdPreviewSurface specular inputs (constants, or a texture's mean)."""

    name: str
    base_color: tuple[float, float, float] = (0.18, 0.18, 0.18)
    roughness: float = 0.5
    metallic: float = 0.0
    ior: float = 1.5
    specular_workflow: bool = False
    specular_color: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def f0(self) -> np.ndarray:
        if self.specular_workflow:
            return np.clip(np.asarray(self.specular_color, np.float64), 0.0, 1.0)
        dielectric = ((1.0 - self.ior) / (1.0 + self.ior)) ** 2
        m = float(np.clip(self.metallic, 0.0, 1.0))
        return (1.0 - m) * dielectric + m * np.clip(np.asarray(self.base_color, np.float64), 0.0, 1.0)

    def alpha(self, alpha_range: tuple[float, float]) -> float:
        return float(np.clip(float(self.roughness) ** 2, *alpha_range))


def material_table(materials: list[Specular], alpha_range: tuple[float, float]) -> np.ndarray:
    """``(M, 4)`` float32 rows ``(F0, alpha)`` (module doc)."""
    return np.array([[*m.f0, m.alpha(alpha_range)] for m in materials], np.float32).reshape(-1, 4)


__all__ = ["Specular", "material_table"]
