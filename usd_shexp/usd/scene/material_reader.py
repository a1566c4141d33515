"""UsdPreviewSurface materials and UsdUVTexture images as :class:`~usd_shexp.capture.scene.Material` (Lambertian).

Part of :mod:`usd_shexp.usd.scene.scene_reader` (its module doc lists what is
read): ``diffuseColor`` (a constant or a UsdUVTexture read through
OpenImageIO and converted with OpenColorIO), ``emissiveColor`` (a texture
contributes its mean), ``scale``/``bias``/``wrapS``/``wrapT``, and the
``st`` primvar a ``UsdPrimvarReader_float2`` names.  Each texture file is
read once, through OpenUSD's asset resolution (:mod:`usd_shexp.usd.assets`); every problem is a :class:`~usd_shexp.usd.scene.scene_reader.SceneWarning`
naming the shader and file.

:func:`specular_inputs` reads, alongside (for ``usd-shexp render``; the
capture side stays Lambertian), each material's ``roughness``, ``metallic``,
``ior``, ``useSpecularWorkflow`` / ``specularColor`` and its base colour: a
constant, or a connected UsdUVTexture's mean (times its scale, plus bias).
"""

from __future__ import annotations

import warnings

import numpy as np
from pxr import UsdShade

from usd_shexp.envmap import colorspace
from usd_shexp.envmap.image_file import ImageFileError, read_image
from usd_shexp.render.materials import Specular
from usd_shexp.capture.scene import Material, SceneWarning

_WRAPS = {"repeat", "clamp", "mirror", "black"}


def _warn(msg: str) -> None:
    warnings.warn(msg, SceneWarning, stacklevel=3)


class MaterialTable:
    """Materials by path, index 0 = default grey; textures read once."""

    def __init__(self, time):
        self.time = time
        self.scene_materials = [Material("<default>")]
        self.index: dict[str, int] = {}
        self.primvar: dict[int, str] = {0: "st"}
        self._textures: dict[tuple, np.ndarray | None] = {}

    def lookup(self, material: UsdShade.Material, prim_path: str) -> int:
        if not material:
            return 0
        key = str(material.GetPath())
        if key not in self.index:
            self.index[key] = self._read(material, prim_path)
        return self.index[key]

    def _read(self, material: UsdShade.Material, prim_path: str) -> int:
        shader = material.ComputeSurfaceSource()[0]
        name = str(material.GetPath())
        shader_id = shader.GetShaderId() if shader else None
        if shader_id != "UsdPreviewSurface":
            what = f"surface shader {shader.GetPath()} ({shader_id or 'no id'})" if shader else "no surface shader"
            _warn(f"{prim_path}: material {name} has {what}, not UsdPreviewSurface; using the default grey")
            return 0
        mat = Material(name)
        varname = "st"
        diffuse = self._input(shader, "diffuseColor", (0.18, 0.18, 0.18))
        if isinstance(diffuse, dict):
            mat.texture, mat.texture_scale, mat.texture_bias, mat.wrap = (
                diffuse["texture"], diffuse["scale"], diffuse["bias"], diffuse["wrap"])
            mat.diffuse = diffuse["fallback"]
            varname = diffuse["varname"]
            if mat.texture is None:
                mat.texture_scale, mat.texture_bias = np.ones(3), np.zeros(3)
        else:
            mat.diffuse = np.asarray(diffuse, np.float64)
        emissive = self._input(shader, "emissiveColor", (0.0, 0.0, 0.0))
        if isinstance(emissive, dict):
            tex = emissive["texture"]
            mean = tex.reshape(-1, 3).mean(0) if tex is not None else emissive["fallback"]
            _warn(f"{prim_path}: material {name}: emissiveColor is textured; using the texture's mean {np.round(mean, 4).tolist()}")
            emissive = mean * emissive["scale"] + emissive["bias"]
        mat.emissive = np.asarray(emissive, np.float64)
        self.scene_materials.append(mat)
        idx = len(self.scene_materials) - 1
        self.primvar[idx] = varname
        return idx

    def _input(self, shader: UsdShade.Shader, name: str, default):
        """A constant ``(3,)`` value or a dict describing a connected UsdUVTexture."""
        inp = shader.GetInput(name)
        if not inp:
            return default
        attrs = inp.GetValueProducingAttributes()
        if not attrs:
            return default
        attr = attrs[0]
        if UsdShade.Output.IsOutput(attr):
            src = UsdShade.Shader(attr.GetPrim())
            if src.GetShaderId() != "UsdUVTexture":
                _warn(f"{shader.GetPath()}: inputs:{name} is connected to {src.GetPath()} "
                      f"({src.GetShaderId()}), which is not supported; using {default}")
                return default
            return self._uv_texture(src, UsdShade.Output(attr).GetBaseName())
        value = attr.Get(self.time)
        return default if value is None else tuple(value)

    def _uv_texture(self, tex: UsdShade.Shader, output: str) -> dict:
        def val(n, d):
            i = tex.GetInput(n)
            if not i:
                return d
            a = i.GetValueProducingAttributes()
            v = a[0].Get(self.time) if a and not UsdShade.Output.IsOutput(a[0]) else None
            return d if v is None else v

        scale = np.array(val("scale", (1, 1, 1, 1)), np.float64)
        bias = np.array(val("bias", (0, 0, 0, 0)), np.float64)
        fallback = np.array(val("fallback", (0, 0, 0, 1)), np.float64)
        channel = {"r": 0, "g": 1, "b": 2, "a": 3}.get(output)
        wrap = []
        for n in ("wrapS", "wrapT"):
            w = val(n, "useMetadata")
            wrap.append(w if w in _WRAPS else "repeat")
        varname = "st"
        st_in = tex.GetInput("st")
        if st_in:
            for a in st_in.GetValueProducingAttributes():
                if UsdShade.Output.IsOutput(a):
                    reader = UsdShade.Shader(a.GetPrim())
                    vi = reader.GetInput("varname")
                    v = vi.GetValueProducingAttributes() if vi else []
                    if v and v[0].Get(self.time):
                        varname = str(v[0].Get(self.time))
        file_in = tex.GetInput("file")
        file_attrs = file_in.GetValueProducingAttributes() if file_in else []
        asset = file_attrs[0].Get(self.time) if file_attrs else None
        image = None
        if asset is None or not asset.path:
            _warn(f"{tex.GetPath()}: UsdUVTexture has no inputs:file; using its fallback {fallback[:3].tolist()}")
        else:
            space_token = val("sourceColorSpace", "auto")
            meta = file_attrs[0].GetColorSpace() if file_attrs[0].HasColorSpace() else ""
            image = self._image(tex, asset, str(space_token), str(meta))
        sel = slice(0, 3) if channel is None else [channel] * 3
        if image is not None and channel is not None:
            image = np.repeat(image[..., channel : channel + 1], 3, axis=-1) if image.shape[2] > channel else None
        elif image is not None:
            image = image[..., :3]
        return {
            "texture": None if image is None else np.ascontiguousarray(image, np.float32),
            "scale": scale[sel], "bias": bias[sel], "fallback": fallback[sel], "wrap": tuple(wrap), "varname": varname,
        }

    def _image(self, tex, asset, space_token: str, meta: str) -> np.ndarray | None:
        """RGBA-or-fewer float image in the working space, or None (with a warning) when unreadable.

        The file is the asset's resolved path, read through OpenUSD's asset resolution
        (:mod:`usd_shexp.usd.assets`: a USDZ package's file reads as a plain one)."""
        where = f"{tex.GetPath()}: inputs:file @{asset.path}@"
        path = asset.resolvedPath
        key = (path or f"unresolved:{tex.GetPath()}:{asset.path}", space_token, meta)  # each missing file warns
        if key in self._textures:
            return self._textures[key]
        img = None
        try:
            if not path:
                raise ImageFileError(f"{asset.path}: does not exist")
            image = read_image(path)
        except ImageFileError as exc:
            found = "texture file not found" if str(exc).endswith("does not exist") else str(exc)
            _warn(f"{where}: {found}; using the texture's fallback")
        else:
            px = image.pixels
            if px.shape[2] < 3:
                px = np.concatenate([np.repeat(px[..., :1], 3, -1), px[..., 1:]], -1)
            space = space_token if space_token in ("raw", "sRGB") else (meta or image.data_color_space)
            try:
                px[..., :3] = colorspace.convert(px[..., :3], space)
            except colorspace.ColorSpaceError as exc:
                _warn(f"{where}: {exc}; reading it as linear")
            img = px
        self._textures[key] = img
        return img


def _specular_value(table: MaterialTable, shader: UsdShade.Shader, name: str, default):
    """A UsdPreviewSurface input as a float or an RGB tuple: its constant, a connected UsdUVTexture's mean, or ``default``."""
    inp = shader.GetInput(name)
    attrs = inp.GetValueProducingAttributes() if inp else []
    if not attrs:
        return default
    if UsdShade.Output.IsOutput(attrs[0]):
        src = UsdShade.Shader(attrs[0].GetPrim())
        if src.GetShaderId() != "UsdUVTexture":
            return default
        tex = table._uv_texture(src, UsdShade.Output(attrs[0]).GetBaseName())
        image = tex["texture"]
        mean = image.reshape(-1, 3).mean(0) if image is not None else np.asarray(tex["fallback"], np.float64)
        value = mean * tex["scale"] + tex["bias"]
        return float(value[0]) if np.isscalar(default) else tuple(float(x) for x in value[:3])
    value = attrs[0].Get(table.time)
    if value is None:
        return default
    return float(value) if np.isscalar(default) else tuple(float(x) for x in value)


def specular_inputs(stage, names: list[str], time) -> list:
    """:class:`usd_shexp.render.materials.Specular` for each material prim path of ``names`` (a scene's
    ``Material.name`` list; a name that is no UsdPreviewSurface material gets the defaults)."""
    table, out = MaterialTable(time), []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SceneWarning)  # the scene reader already warned about these textures
        for name in names:
            prim = stage.GetPrimAtPath(name) if name.startswith("/") else None
            shader = UsdShade.Material(prim).ComputeSurfaceSource()[0] if prim and prim.IsA(UsdShade.Material) else None
            if not shader or shader.GetShaderId() != "UsdPreviewSurface":
                out.append(Specular(name))
                continue
            v = lambda key, d: _specular_value(table, shader, key, d)  # noqa: E731
            out.append(Specular(name, base_color=v("diffuseColor", (0.18, 0.18, 0.18)), roughness=v("roughness", 0.5),
                                metallic=v("metallic", 0.0), ior=v("ior", 1.5),
                                specular_workflow=bool(v("useSpecularWorkflow", 0.0)),
                                specular_color=v("specularColor", (0.0, 0.0, 0.0))))
    return out


__all__ = ["MaterialTable", "specular_inputs"]
