"""The G-buffer: the scene's triangles rasterised once per frame (pxr-free).

Every :class:`usd_shexp.capture.scene.Mesh` of the scene is drawn as the
bake's ray caster sees it: world-space triangles, flat (one geometric
normal a face, ``(b - a) x (c - a)``: the scene holds no shading normals),
two-sided (the normal is turned toward the camera), one sample per pixel,
no anti-aliasing.  Two RGBA32F targets:

* ``position``: world position ``xyz`` (stage frame, stage units), ``w`` 1
  where a triangle covers the pixel, 0 elsewhere;
* ``normal``: the unit normal facing the viewer ``xyz``, ``w`` the scene
  material index (an exact float).

Arrays read back are ``(H, W, 4)`` float32 with row 0 the TOP of the frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

VERTEX = """#version 430
uniform mat4 view_projection;
in vec3 in_position;
in vec3 in_normal;
in int in_material;
out vec3 world_position;
out vec3 world_normal;
flat out int material;
void main() {
    world_position = in_position;
    world_normal = in_normal;
    material = in_material;
    gl_Position = view_projection * vec4(in_position, 1.0);
}
"""

FRAGMENT = """#version 430
uniform vec3 camera_position;
in vec3 world_position;
in vec3 world_normal;
flat in int material;
layout(location = 0) out vec4 out_position;
layout(location = 1) out vec4 out_normal;
void main() {
    vec3 n = normalize(world_normal);
    if (dot(n, camera_position - world_position) < 0.0) n = -n;
    out_position = vec4(world_position, 1.0);
    out_normal = vec4(n, float(material));
}
"""


def triangle_soup(scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(positions (3T, 3) float32, normals (3T, 3) float32, materials (3T,) int32)``: every triangle's corners,
    its unit geometric normal and its material at each; degenerate triangles (zero area) left out."""
    pos, nrm, mat = [], [], []
    for mesh in scene.meshes:
        tri = mesh.vertices[mesh.faces]  # (F, 3, 3) float64
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        length = np.linalg.norm(normal, axis=1)
        keep = length > 0
        pos.append(tri[keep].reshape(-1, 3))
        nrm.append(np.repeat(normal[keep] / length[keep, None], 3, axis=0))
        mat.append(np.repeat(mesh.material[keep], 3))
    if not pos:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32), np.zeros(0, np.int32)
    return (np.concatenate(pos).astype(np.float32), np.concatenate(nrm).astype(np.float32),
            np.concatenate(mat).astype(np.int32))


@dataclass
class GBuffer:
    """The rasterised frame: ``position`` and ``normal`` moderngl textures (module doc) and their arrays."""

    position_texture: object
    normal_texture: object
    position: np.ndarray
    normal: np.ndarray

    @property
    def covered(self) -> np.ndarray:
        """``(H, W)`` bool: pixels a triangle covers."""
        return self.position[..., 3] > 0.5

    @property
    def material(self) -> np.ndarray:
        """``(H, W)`` int: the scene material index per pixel (0 where nothing is covered)."""
        return np.rint(self.normal[..., 3]).astype(np.int64)

    def release(self) -> None:
        self.position_texture.release()
        self.normal_texture.release()


def _read(texture) -> np.ndarray:
    w, h = texture.size
    return np.frombuffer(texture.read(), np.float32).reshape(h, w, 4)[::-1].copy()


def rasterise(ctx, scene, camera) -> GBuffer:
    """The G-buffer of ``scene`` seen by ``camera`` (:class:`usd_shexp.render.camera.Camera`)."""
    import moderngl

    w, h = camera.size
    positions, normals, materials = triangle_soup(scene)
    targets = [ctx.texture((w, h), 4, dtype="f4") for _ in range(2)]
    depth = ctx.depth_texture((w, h))
    fbo = ctx.framebuffer(color_attachments=targets, depth_attachment=depth)
    fbo.use()
    fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
    if len(positions):
        program = ctx.program(vertex_shader=VERTEX, fragment_shader=FRAGMENT)
        program["view_projection"].write(np.ascontiguousarray(camera.view_projection.T, np.float32).tobytes())
        program["camera_position"].value = tuple(float(x) for x in camera.position)
        buffers = [ctx.buffer(np.ascontiguousarray(a).tobytes()) for a in (positions, normals, materials)]
        vao = ctx.vertex_array(program, [(buffers[0], "3f", "in_position"), (buffers[1], "3f", "in_normal"),
                                         (buffers[2], "1i", "in_material")])
        ctx.enable(moderngl.DEPTH_TEST)
        vao.render(moderngl.TRIANGLES)
        ctx.disable(moderngl.DEPTH_TEST)
        ctx.finish()
        for obj in (vao, *buffers, program):
            obj.release()
    out = GBuffer(targets[0], targets[1], _read(targets[0]), _read(targets[1]))
    fbo.release()
    depth.release()
    return out


__all__ = ["GBuffer", "rasterise", "triangle_soup"]
