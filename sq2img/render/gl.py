"""Rasterising scenes with OpenGL (OSMesa or EGL, through pyrender's platforms).

Depth and instance ids come from one lean pass: every primitive of the frame sits in one vertex
buffer (with its object index as a vertex attribute), drawn with a single call into a float
linear-depth target and an integer id target. The buffer is uploaded again only when the frame's
geometry changes. pyrender's own scene renderer costs milliseconds per node, which is why it is
kept for the lit preview only, a second pass that runs when a preview is asked for.

Primitives far from the camera are meshed more coarsely (level of detail), keeping the chord error
of their outlines under half a pixel.
"""

from __future__ import annotations

import ctypes
import math
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ..errors import Sq2imgError
from .meshes import MeshCache, concatenate_arrays
from .platform import DEBIAN_PACKAGES, import_pyrender

if TYPE_CHECKING:
    from ..scene import Primitive, SceneObject

BACKGROUND = (1.0, 1.0, 1.0)
_SUBPIXEL_SAG = 0.5  # allowed chord error of a primitive's outline, in pixels

_DEPTH_VERTEX_SHADER = """#version 330 core
layout(location = 0) in vec3 position;
layout(location = 1) in float instance;
uniform mat4 view_projection;
uniform mat4 view;
invariant gl_Position;  // the normal pass must hit exactly these depths
out float view_depth;
flat out uint instance_id;
void main() {
    gl_Position = view_projection * vec4(position, 1.0);
    view_depth = -(view * vec4(position, 1.0)).z;
    instance_id = uint(instance + 0.5);
}
"""

_DEPTH_FRAGMENT_SHADER = """#version 330 core
in float view_depth;
flat in uint instance_id;
layout(location = 0) out float depth_out;
layout(location = 1) out uint instance_out;
void main() {
    depth_out = view_depth;
    instance_out = instance_id;
}
"""

_NORMAL_VERTEX_SHADER = """#version 330 core
layout(location = 0) in vec3 position;
layout(location = 2) in vec3 rotation_x;  // columns of the primitive's local-to-world rotation
layout(location = 3) in vec3 rotation_y;
layout(location = 4) in vec3 rotation_z;
layout(location = 5) in vec3 centre;
layout(location = 6) in vec3 semi_axes;
layout(location = 7) in vec2 exponents;
uniform mat4 view_projection;
uniform mat4 view;
uniform vec3 eye;
invariant gl_Position;
out vec3 local_position;
flat out mat3 local_to_camera;
flat out vec3 local_eye;
flat out vec3 axes;
flat out vec2 shape;
void main() {
    gl_Position = view_projection * vec4(position, 1.0);
    mat3 rotation = mat3(rotation_x, rotation_y, rotation_z);
    local_position = transpose(rotation) * (position - centre);
    local_eye = transpose(rotation) * (eye - centre);
    local_to_camera = mat3(view) * rotation;
    axes = semi_axes;
    shape = exponents;
}
"""

# Normals are exact: the fragment's mesh point (inside the surface by the chord error) is moved
# along the pixel's ray onto the surface by Newton steps on the gauge's log, (e1/2) log F, and the
# normal is that function's gradient there. Both are written in log space (as sq2img.superquadric
# does) so exponents down to 0.02 neither overflow nor underflow:
#   d/dx (e1/2) log F = A^(e2/e1 - 1) X^(2/e2 - 1) sign(x) / (a1 F),  A = X^(2/e2) + Y^(2/e2),  X = |x| / a1
#   d/dz (e1/2) log F = Z^(2/e1 - 1) sign(z) / (a3 F).
# That costs a few logs and exps per fragment, so it runs in a second pass over the visible
# fragments only: depth test EQUAL against the first pass, and a stencil that lets only the first
# of equally deep fragments through, as the first pass's LESS test did.
_NORMAL_FRAGMENT_SHADER = """#version 330 core
in vec3 local_position;
flat in mat3 local_to_camera;
flat in vec3 local_eye;
flat in vec3 axes;
flat in vec2 shape;
layout(location = 2) out vec4 normal_out;
const int NEWTON_STEPS = 4;

float gauge_log(vec3 p, out vec3 gradient) {
    float e1 = shape.x, e2 = shape.y;
    vec3 logs = log(max(abs(p) / axes, vec3(1e-30)));
    vec2 ring = logs.xy * (2.0 / e2);
    float top = max(ring.x, ring.y);
    float log_ring = top + log(exp(ring.x - top) + exp(ring.y - top));
    float u = log_ring * (e2 / e1), w = logs.z * (2.0 / e1);
    float high = max(u, w);
    float log_f = high + log(exp(u - high) + exp(w - high));
    vec3 g = vec3((e2 / e1 - 1.0) * log_ring + (2.0 / e2 - 1.0) * logs.xy, (2.0 / e1 - 1.0) * logs.z);
    gradient = sign(p) * exp(g - log(axes) - log_f);
    return 0.5 * e1 * log_f;
}

void main() {
    vec3 ray = normalize(local_position - local_eye);
    float limit = 0.1 * min(axes.x, min(axes.y, axes.z));
    vec3 q = local_position, step_gradient;
    float h = gauge_log(q, step_gradient);
    vec3 gradient = step_gradient;
    float best = abs(h);
    for (int i = 0; i < NEWTON_STEPS; ++i) {  // grazing rays may not converge: keep the best point
        float slope = dot(step_gradient, ray);
        if (best < 1e-6 || abs(slope) < 1e-6) break;
        q += clamp(-h / slope, -limit, limit) * ray;
        h = gauge_log(q, step_gradient);
        if (abs(h) < best) {
            best = abs(h);
            gradient = step_gradient;
        }
    }
    vec3 normal = local_to_camera * gradient;
    float length_ = length(normal);
    // OpenCV camera axes: x right, y down, z forward
    normal_out = vec4(length_ > 0.0 ? normal * vec3(1.0, -1.0, -1.0) / length_ : vec3(0.0), 0.0);
}
"""


def level_of_detail(
    primitives: Sequence[Primitive], world_to_camera: np.ndarray, focal: float, resolution: int, near: float
) -> list[int]:
    """Mesh resolution per primitive: enough segments that its outline sags at most half a pixel.

    A circle of radius ``R`` pixels drawn with ``n`` segments sags ``R (1 - cos(pi / n)) ~ R pi^2 / (2 n^2)``,
    so ``n = pi sqrt(R / (2 sag))``, rounded up to a multiple of 4, between 8 and ``resolution``.

    Returns
    -------
    list of int
    """
    centres = np.array([p.translation for p in primitives], dtype=np.float64)
    radii = np.linalg.norm(np.array([p.scale for p in primitives], dtype=np.float64), axis=1)
    depth = -(centres @ world_to_camera[2, :3] + world_to_camera[2, 3])
    closest = depth - radii
    pixels = focal * radii / np.maximum(closest, near)
    segments = np.pi * np.sqrt(pixels / (2 * _SUBPIXEL_SAG))
    levels = np.clip(np.ceil(segments / 4) * 4, 8, resolution)
    levels[closest <= near] = resolution
    return [int(n) for n in levels]


def _create_context(pyrender, platform):
    """A pyrender platform context (OpenGL 3.3 core) that renders only into our own framebuffers."""
    if platform == "egl":
        from pyrender.platforms import egl

        device = egl.get_device_by_index(int(os.environ.get("EGL_DEVICE_ID", "0")))
        context = egl.EGLPlatform(1, 1, device=device)
    else:
        from pyrender.platforms.osmesa import OSMesaPlatform

        context = OSMesaPlatform(1, 1)
    context.init_context()
    context.make_current()
    return context


_TARGETS = (  # (storage, attachment) of the depth pass's render targets; None: the depth buffer
    ("GL_R32F", 0),
    ("GL_R16UI", 1),
    ("GL_RGBA32F", 2),
    ("GL_DEPTH24_STENCIL8", None),
)
_SHAPE_ATTRIBUTES = (3, 3, 3, 3, 3, 2)  # per-vertex floats of locations 2..7: rotation columns, centre, axes, exponents


class _DepthPass:
    """The single-draw depth, instance and normal pass, with its own context, program, buffers and targets."""

    def __init__(self, pyrender, platform):
        from OpenGL import GL
        from OpenGL.GL import shaders

        self.gl = GL
        self.context = _create_context(pyrender, platform)
        self.programs = {}
        for name, (vertex, fragment) in {
            "depth": (_DEPTH_VERTEX_SHADER, _DEPTH_FRAGMENT_SHADER),
            "normal": (_NORMAL_VERTEX_SHADER, _NORMAL_FRAGMENT_SHADER),
        }.items():
            program = shaders.compileProgram(
                shaders.compileShader(vertex, GL.GL_VERTEX_SHADER),
                shaders.compileShader(fragment, GL.GL_FRAGMENT_SHADER),
            )
            uniforms = {n: GL.glGetUniformLocation(program, n) for n in ("view_projection", "view", "eye")}
            self.programs[name] = (program, uniforms)
        self.vao = GL.glGenVertexArrays(1)
        self.buffers = GL.glGenBuffers(4)
        self.framebuffer = None
        self.size = None
        self.index_count = 0
        self.geometry = None

    def _targets(self, width, height):
        GL = self.gl
        if self.size == (width, height):
            return
        if self.framebuffer is not None:
            GL.glDeleteFramebuffers(1, [self.framebuffer])
            GL.glDeleteRenderbuffers(len(_TARGETS), self.renderbuffers)
        self.framebuffer = GL.glGenFramebuffers(1)
        self.renderbuffers = GL.glGenRenderbuffers(len(_TARGETS))
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.framebuffer)
        for buffer, (storage, index) in zip(self.renderbuffers, _TARGETS, strict=True):
            attachment = GL.GL_DEPTH_STENCIL_ATTACHMENT if index is None else GL.GL_COLOR_ATTACHMENT0 + index
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, buffer)
            GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, getattr(GL, storage), width, height)
            GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, attachment, GL.GL_RENDERBUFFER, buffer)
        if GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER) != GL.GL_FRAMEBUFFER_COMPLETE:
            raise Sq2imgError(
                "this OpenGL driver cannot render to GL_R32F + GL_R16UI + GL_RGBA32F targets; use --gl raycast"
            )
        self.size = (width, height)

    def upload(self, geometry, vertices, instances, shapes, faces):
        """Replace the vertex buffers unless ``geometry`` (a hashable description) is unchanged.

        ``shapes`` (V, 17) float32 holds each vertex's primitive: rotation columns, centre, semi-axes
        and exponents, from which the fragment shader evaluates the exact normal.
        """
        if geometry == self.geometry:
            return
        GL = self.gl
        GL.glBindVertexArray(self.vao)
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, self.buffers[0])
        GL.glBufferData(GL.GL_ARRAY_BUFFER, vertices.nbytes, vertices, GL.GL_STATIC_DRAW)
        GL.glEnableVertexAttribArray(0)
        GL.glVertexAttribPointer(0, 3, GL.GL_FLOAT, False, 0, None)
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, self.buffers[1])
        GL.glBufferData(GL.GL_ARRAY_BUFFER, instances.nbytes, instances, GL.GL_STATIC_DRAW)
        GL.glEnableVertexAttribArray(1)
        GL.glVertexAttribPointer(1, 1, GL.GL_FLOAT, False, 0, None)
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, self.buffers[3])
        GL.glBufferData(GL.GL_ARRAY_BUFFER, shapes.nbytes, shapes, GL.GL_STATIC_DRAW)
        stride, offset = shapes.shape[1] * 4, 0
        for location, size in enumerate(_SHAPE_ATTRIBUTES, start=2):
            GL.glEnableVertexAttribArray(location)
            GL.glVertexAttribPointer(location, size, GL.GL_FLOAT, False, stride, ctypes.c_void_p(offset))
            offset += size * 4
        GL.glBindBuffer(GL.GL_ELEMENT_ARRAY_BUFFER, self.buffers[2])
        GL.glBufferData(GL.GL_ELEMENT_ARRAY_BUFFER, faces.nbytes, faces, GL.GL_STATIC_DRAW)
        GL.glBindVertexArray(0)
        self.index_count = int(faces.size)
        self.geometry = geometry

    def draw(self, view_projection, view, width, height, normals=True):
        """Draw the uploaded geometry; returns depth (H, W) float32, ids (H, W) uint16 and camera-space
        normals (H, W, 3) float32 (OpenCV axes; None unless ``normals``), top row first."""
        GL = self.gl
        self.context.make_current()
        self._targets(width, height)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.framebuffer)
        GL.glDrawBuffers(3, [GL.GL_COLOR_ATTACHMENT0, GL.GL_COLOR_ATTACHMENT1, GL.GL_COLOR_ATTACHMENT2])
        GL.glViewport(0, 0, width, height)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glEnable(GL.GL_CULL_FACE)  # meshes are closed with outward faces, as a ray caster sees them
        GL.glCullFace(GL.GL_BACK)
        GL.glClearBufferfv(GL.GL_COLOR, 0, np.zeros(4, np.float32))
        GL.glClearBufferuiv(GL.GL_COLOR, 1, np.zeros(4, np.uint32))
        GL.glClearBufferfv(GL.GL_COLOR, 2, np.zeros(4, np.float32))
        GL.glClearBufferfi(GL.GL_DEPTH_STENCIL, 0, 1.0, 0)
        if self.index_count:
            GL.glBindVertexArray(self.vao)
            self._pass("depth", view_projection, view)
            if normals:  # the same triangles again, shading only the fragments that won the depth test
                GL.glDrawBuffers(3, [GL.GL_NONE, GL.GL_NONE, GL.GL_COLOR_ATTACHMENT2])
                GL.glDepthFunc(GL.GL_EQUAL)
                GL.glDepthMask(GL.GL_FALSE)
                GL.glEnable(GL.GL_STENCIL_TEST)
                GL.glStencilFunc(GL.GL_EQUAL, 0, 0xFF)
                GL.glStencilOp(GL.GL_KEEP, GL.GL_KEEP, GL.GL_INCR)
                self._pass("normal", view_projection, view)
                GL.glDisable(GL.GL_STENCIL_TEST)
                GL.glDepthMask(GL.GL_TRUE)
            GL.glBindVertexArray(0)
            GL.glUseProgram(0)
        depth = np.empty((height, width), np.float32)
        ids = np.empty((height, width), np.uint16)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
        GL.glReadPixels(0, 0, width, height, GL.GL_RED, GL.GL_FLOAT, depth)
        GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT1)
        GL.glReadPixels(0, 0, width, height, GL.GL_RED_INTEGER, GL.GL_UNSIGNED_SHORT, ids)
        surface = None
        if normals:
            surface = np.empty((height, width, 3), np.float32)
            GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT2)
            GL.glReadPixels(0, 0, width, height, GL.GL_RGB, GL.GL_FLOAT, surface)
            surface = surface[::-1]
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        return depth[::-1], ids[::-1], surface

    def _pass(self, name, view_projection, view):
        GL = self.gl
        program, uniforms = self.programs[name]
        GL.glUseProgram(program)
        GL.glUniformMatrix4fv(uniforms["view_projection"], 1, GL.GL_TRUE, view_projection.astype(np.float32))
        GL.glUniformMatrix4fv(uniforms["view"], 1, GL.GL_TRUE, view.astype(np.float32))
        if uniforms["eye"] >= 0:
            GL.glUniform3fv(uniforms["eye"], 1, np.linalg.inv(view)[:3, 3].astype(np.float32))
        GL.glDrawElements(GL.GL_TRIANGLES, self.index_count, GL.GL_UNSIGNED_INT, ctypes.c_void_p(0))

    def close(self):
        """Free the GL objects and the context."""
        self.context.make_current()
        GL = self.gl
        if self.framebuffer is not None:
            GL.glDeleteFramebuffers(1, [self.framebuffer])
            GL.glDeleteRenderbuffers(len(_TARGETS), self.renderbuffers)
        GL.glDeleteBuffers(4, self.buffers)
        GL.glDeleteVertexArrays(1, [self.vao])
        for program, _ in self.programs.values():
            GL.glDeleteProgram(program)
        _release_context(self.context)


def _shape_rows(primitives):
    """(P, 17) float32 per primitive: rotation columns, centre, semi-axes, exponents (the shader's layout)."""
    return np.array(
        [[*p.rotation_matrix.T.ravel(), *p.translation, *p.scale, *p.exponents] for p in primitives],
        dtype=np.float32,
    )


def _release_context(context):
    """Destroy a pyrender platform's context.

    pyrender's EGL platform also terminates its display, which EGL shares between every context on
    the device, and would end the other renderers of the process; so for EGL only the context is
    destroyed (the display lives until the process ends).
    """
    if not hasattr(context, "_egl_context"):
        context.delete_context()
        return
    from OpenGL.EGL import EGL_NO_CONTEXT, EGL_NO_SURFACE, eglDestroyContext, eglMakeCurrent

    display = context._egl_display
    if display is not None and context._egl_context is not None:
        eglMakeCurrent(display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT)
        eglDestroyContext(display, context._egl_context)
    context._egl_context = context._egl_display = None  # makes the platform's own delete a no-op


class GLBackend:
    """Renders depth, instance indices and a preview on OpenGL.

    Parameters
    ----------
    platform : {"osmesa", "egl"}
    meshes : MeshCache
        Shared primitive meshes.
    level_of_detail : bool
        Coarser meshes for primitives that are small on screen (see :func:`level_of_detail`).
    """

    def __init__(self, platform: str, meshes: MeshCache, level_of_detail: bool = True) -> None:
        self.platform = platform
        self.meshes = meshes
        self.level_of_detail = level_of_detail
        self._pyrender = import_pyrender(platform)
        try:
            self._depth_pass = _DepthPass(self._pyrender, platform)
        except Sq2imgError:
            raise
        except Exception as exc:  # driver-specific errors from EGL/OSMesa context creation
            raise Sq2imgError(
                f"cannot create an OpenGL 3.3 context with {platform} ({type(exc).__name__}: {exc}); check the drivers"
                f" (Debian: {DEBIAN_PACKAGES[platform]}) or use --gl {'osmesa' if platform == 'egl' else 'raycast'}"
            ) from exc
        self._preview = None  # pyrender.OffscreenRenderer, created on the first preview
        self._preview_key = None  # what the cached preview mesh holds
        self._preview_mesh_cached = None

    def _frame_geometry(self, objects, world_to_camera, K, near):
        primitives = [p for obj in objects for p in obj.primitives]
        owners = [i for i, obj in enumerate(objects, start=1) for _ in obj.primitives]
        if self.level_of_detail:
            levels = level_of_detail(primitives, world_to_camera, K[1, 1], self.meshes.resolution, near)
        else:
            levels = [self.meshes.resolution] * len(primitives)
        geometry = tuple(zip(primitives, levels, owners, strict=True))
        if geometry == self._depth_pass.geometry:
            return geometry, None
        parts = self.meshes.get_many(primitives, levels)
        sizes = np.array([len(v) for v, _, _ in parts])
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.uint32)
        vertices = np.concatenate([v for v, _, _ in parts])
        instances = np.repeat(np.asarray(owners, dtype=np.float32), sizes)
        shapes = np.repeat(_shape_rows(primitives), sizes, axis=0)
        faces = np.concatenate([f + o for (_, _, f), o in zip(parts, offsets, strict=True)])
        return geometry, (vertices, instances, shapes, faces)

    def render(
        self,
        objects: Sequence[SceneObject],
        colors: Sequence[ArrayLike],
        pose: np.ndarray,
        K: np.ndarray,
        width: int,
        height: int,
        near: float,
        far: float,
        preview: bool = True,
        normals: bool = True,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Render one view.

        Parameters
        ----------
        objects : sequence of SceneObject
        colors : sequence of (3,) RGB in [0, 1], one per object
        pose : (4, 4) camera-to-world (OpenGL axes)
        K : (3, 3) intrinsics in pixels
        width, height : int
        near, far : float
            Clipping planes in scene units.
        preview : bool
            Also render the lit colour image.
        normals : bool
            Also compute the normals (a second pass over the visible fragments).

        Returns
        -------
        depth : (H, W) float32
            z-depth in scene units, 0 where nothing is hit.
        instances : (H, W) uint16
            1-based object index, 0 for the background.
        normals : (H, W, 3) float32 or None
            Unit outward normals in camera space, OpenCV axes (x right, y down, z forward), from the
            gradient of the inside-outside function at the visible surface point; 0 where nothing
            is hit; None unless ``normals``.
        color : (H, W, 3) uint8 or None
        """
        view = np.linalg.inv(pose)
        projection = self._pyrender.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], near, far)
        projection = projection.get_projection_matrix(width, height)
        self._depth_pass.context.make_current()
        geometry, arrays = self._frame_geometry(objects, view, K, near)
        if arrays is not None:
            self._depth_pass.upload(geometry, *arrays)
        depth, instances, normal_map = self._depth_pass.draw(projection @ view, view, int(width), int(height), normals)
        color = self._render_preview(objects, colors, pose, K, width, height, near, far) if preview else None
        return depth, instances, normal_map, color

    def _preview_mesh(self, objects, colors):
        """All objects as one vertex-coloured pyrender mesh (one node: pyrender's cost is per node)."""
        key = tuple(
            (obj.primitives, tuple(float(c) for c in color)) for obj, color in zip(objects, colors, strict=True)
        )
        if key != self._preview_key:
            pyrender = self._pyrender
            every = self.meshes.get_many([p for obj in objects for p in obj.primitives])  # one bar for all
            parts, start = [], 0
            for obj in objects:
                parts.append(concatenate_arrays(every[start : start + len(obj.primitives)]))
                start += len(obj.primitives)
            sizes = np.array([len(v) for v, _, _ in parts])
            offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.uint32)
            rgba = np.repeat(
                np.column_stack([np.asarray(colors, dtype=np.float32), np.ones(len(parts))]), sizes, axis=0
            )
            material = pyrender.MetallicRoughnessMaterial(metallicFactor=0.0, roughnessFactor=0.9)
            primitive = pyrender.Primitive(
                np.concatenate([v for v, _, _ in parts]),
                np.concatenate([n for _, n, _ in parts]),
                color_0=rgba.astype(np.float32),
                indices=np.concatenate([f + o for (_, _, f), o in zip(parts, offsets, strict=True)]),
                material=material,
            )
            self._preview_mesh_cached = pyrender.Mesh([primitive])
            self._preview_key = key
        return self._preview_mesh_cached

    def _render_preview(self, objects, colors, pose, K, width, height, near, far):
        pyrender = self._pyrender
        if self._preview is None:
            self._preview = pyrender.OffscreenRenderer(width, height)
        self._preview.viewport_width, self._preview.viewport_height = int(width), int(height)
        scene = pyrender.Scene(bg_color=(*BACKGROUND, 1.0), ambient_light=(0.3, 0.3, 0.3))
        scene.add(pyrender.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], znear=near, zfar=far), pose=pose)
        scene.add(self._preview_mesh(objects, colors))
        _add_lights(pyrender, scene, pose)
        color, _ = self._preview.render(scene)
        return np.ascontiguousarray(color)

    def close(self) -> None:
        """Release the GL contexts."""
        if self._depth_pass is not None:
            self._depth_pass.close()
            self._depth_pass = None  # type: ignore[assignment]  # closed: render no more
        if self._preview is not None:
            # OffscreenRenderer.delete() would terminate a shared EGL display: release its parts here
            self._preview._platform.make_current()
            self._preview._renderer.delete()
            _release_context(self._preview._platform)
            self._preview = None
        self._preview_key = self._preview_mesh_cached = None


def _add_lights(pyrender, scene, pose):
    """A head light tilted 20 degrees above the view direction plus a soft light from straight above."""
    head = np.array(pose, dtype=np.float64)
    tilt = math.radians(20.0)
    rotation = np.array([[1, 0, 0], [0, math.cos(tilt), -math.sin(tilt)], [0, math.sin(tilt), math.cos(tilt)]])
    head[:3, :3] = head[:3, :3] @ rotation
    scene.add(pyrender.DirectionalLight(intensity=1.6), pose=head)
    scene.add(pyrender.DirectionalLight(intensity=0.9), pose=np.eye(4))
