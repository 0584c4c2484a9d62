"""GL depth renderer: moderngl on EGL, many hypotheses per draw.

On these machines EGL gives Mesa llvmpipe (a CPU rasteriser whose vertex work is single
threaded), so the cost is triangles x hypotheses plus pixels x hypotheses; batching removes the
per-hypothesis draw, pass and readback overheads. How a batch of up to `batch` is scored:

1. Their skinning matrices go into one float texture (three vec4 rows per bone, one texel row
   per hypothesis).
2. One instanced draw: gl_InstanceID picks the hypothesis; the vertex shader skins, projects
   with the pinhole model into that hypothesis' tile of a depth atlas and clips to the tile with
   four gl_ClipDistance planes, so nothing bleeds into a neighbour. The target is depth only:
   the standard perspective depth is affine in screen space, so it is exactly the reference's
   1/z interpolation; it is turned back into z where it is read.
3. An error pass over the atlas writes the per-pixel error of `ErrorModel` against the observed
   subject depth (one W x H texture shared by every tile) into an R32F texture.
4. Mipmaps reduce it: tiles are padded to multiples of 2^L so level L averages whole-tile
   blocks exactly; the CPU sums the few texels per tile at level L and scales by 4^L.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import moderngl
import numpy as np

from tracker.render import Camera, DepthRenderer, ErrorModel, OpenGLUnavailable
from tracker.skin import SkinnedMesh

GL_VERSION = 330
MAX_LEVEL = 6

_DEPTH_VS = """
#version 330
uniform sampler2D bones;   // texel (3 b + r, h): row r of bone b's skinning matrix, hypothesis h
uniform vec2 focal;        // fx, fy
uniform vec2 centre;       // cx + 0.5, cy + 0.5: window coordinates of the optical axis
uniform vec2 image_size;   // W, H
uniform vec2 tile_size;    // padded tile size, pixels
uniform int tile_cols;
uniform vec2 atlas_size;
uniform vec2 clip_z;       // z_clip = clip_z.x z + clip_z.y: the usual near/far mapping

in vec3 in_position;
in ivec4 in_bones;
in vec4 in_weights;

out float gl_ClipDistance[4];

void main() {
    int h = gl_InstanceID;
    vec4 r0 = vec4(0.0), r1 = vec4(0.0), r2 = vec4(0.0);
    for (int k = 0; k < 4; ++k) {
        int c = 3 * in_bones[k];
        r0 += in_weights[k] * texelFetch(bones, ivec2(c, h), 0);
        r1 += in_weights[k] * texelFetch(bones, ivec2(c + 1, h), 0);
        r2 += in_weights[k] * texelFetch(bones, ivec2(c + 2, h), 0);
    }
    vec4 p = vec4(in_position, 1.0);
    vec3 x = vec3(dot(r0, p), dot(r1, p), dot(r2, p));
    vec2 origin = vec2(h % tile_cols, h / tile_cols) * tile_size;
    // Window position origin + centre + focal * x.xy / z, in clip coordinates (times w = z).
    vec2 xy = (2.0 * (origin + centre) / atlas_size - 1.0) * x.z + (2.0 * focal / atlas_size) * x.xy;
    vec2 lo = (2.0 * origin / atlas_size - 1.0) * x.z;
    vec2 hi = (2.0 * (origin + image_size) / atlas_size - 1.0) * x.z;
    gl_Position = vec4(xy, clip_z.x * x.z + clip_z.y, x.z);
    gl_ClipDistance[0] = xy.x - lo.x;
    gl_ClipDistance[1] = hi.x - xy.x;
    gl_ClipDistance[2] = xy.y - lo.y;
    gl_ClipDistance[3] = hi.y - xy.y;
}
"""

_DEPTH_FS = """
#version 330
void main() {}
"""

_FULLSCREEN_VS = """
#version 330
void main() {
    vec2 p = vec2((gl_VertexID << 1) & 2, gl_VertexID & 2);
    gl_Position = vec4(2.0 * p - 1.0, 0.0, 1.0);
}
"""

_ERROR_FS = """
#version 330
uniform sampler2D depth;     // the atlas' window depth, 1 = nothing drawn
uniform sampler2D observed;  // W x H subject depth z, metres, 0 = not subject
uniform ivec2 image_size;
uniform ivec2 tile_size;
uniform vec2 linear_z;       // z = linear_z.x / (linear_z.y - d): window depth d back to z
uniform float truncation;
uniform int window;

out float error;

float rendered_z(ivec2 p) {
    float d = texelFetch(depth, p, 0).r;
    return d < 1.0 ? linear_z.x / (linear_z.y - d) : 0.0;
}

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    ivec2 local = p % tile_size;
    if (any(greaterThanEqual(local, image_size))) {
        error = 0.0;  // tile padding
        return;
    }
    ivec2 origin = p - local;
    float zm = texelFetch(observed, local, 0).r;
    float zr = rendered_z(p);
    if (zr > 0.0 && zm > 0.0) {
        float d = abs(zr - zm);
        for (int dy = -window; dy <= window; ++dy) {
            for (int dx = -window; dx <= window; ++dx) {
                ivec2 q = local + ivec2(dx, dy);
                if (all(greaterThanEqual(q, ivec2(0))) && all(lessThan(q, image_size))) {
                    float zq = rendered_z(origin + q);
                    if (zq > 0.0) d = min(d, abs(zq - zm));
                }
            }
        }
        error = min(d, truncation);
    } else {
        error = (zr > 0.0 || zm > 0.0) ? truncation : 0.0;
    }
}
"""

_MISSING_GL = (
    "could not create an OpenGL context through EGL ({cause}); install the system packages "
    "'libegl1 libgl1 libgl1-mesa-dri' (Debian/Ubuntu: apt-get install libegl1 libgl1 "
    'libgl1-mesa-dri) or use the numpy renderer with backend="ref" (much slower)'
)


def create_context() -> moderngl.Context:
    """A headless GL context on EGL, or OpenGLUnavailable saying what to install."""
    try:
        return moderngl.create_standalone_context(backend="egl", require=GL_VERSION)
    except Exception as exc:  # moderngl/glcontext raise bare Exceptions for every cause
        raise OpenGLUnavailable(_MISSING_GL.format(cause=exc)) from exc


@dataclass(frozen=True)
class AtlasLayout:
    """Where each hypothesis' tile lies in the atlas and which mip level sums the tiles."""

    tile_w: int
    tile_h: int
    cols: int
    rows: int
    level: int

    @classmethod
    def for_camera(cls, camera: Camera, batch: int, max_size: int) -> AtlasLayout:
        """Pad tiles to multiples of 2^level, trading padding pixels for fewer texels read.

        Padding costs error-pass and mipmap work on every pixel; reading level L costs one
        texel per 4^L pixels; so minimise padded area * (1 + 4^-L).
        """

        def padded(level: int) -> tuple[int, int]:
            s = 1 << level
            return -(-camera.width // s) * s, -(-camera.height // s) * s

        def cost(level: int) -> float:
            w, h = padded(level)
            return w * h * (1.0 + 4.0**-level)

        level = min(range(MAX_LEVEL + 1), key=cost) if batch > 1 else 0
        tile_w, tile_h = padded(level)
        cols = math.ceil(math.sqrt(batch))
        rows = math.ceil(batch / cols)
        if cols * tile_w > max_size or rows * tile_h > max_size:
            raise ValueError(
                f"a batch of {batch} tiles of {tile_w}x{tile_h} exceeds the GL texture size "
                f"limit {max_size}; use a smaller batch"
            )
        return cls(tile_w, tile_h, cols, rows, level)

    @property
    def size(self) -> tuple[int, int]:
        return self.cols * self.tile_w, self.rows * self.tile_h

    def tile_sums(self, reduced: np.ndarray, n: int) -> np.ndarray:
        """Level-`level` texels (rows, cols) -> (n,) per-tile sums at full resolution."""
        s = 1 << self.level
        blocks = reduced.reshape(self.rows, self.tile_h // s, self.cols, self.tile_w // s)
        sums = blocks.sum(axis=(1, 3), dtype=np.float64).reshape(-1)[:n]
        return sums * float(s * s)

    def cut_tiles(self, atlas: np.ndarray, n: int, width: int, height: int) -> np.ndarray:
        """(atlas_h, atlas_w) image -> (n, height, width) images of the first n tiles."""
        tiles = atlas.reshape(self.rows, self.tile_h, self.cols, self.tile_w)
        tiles = tiles.transpose(0, 2, 1, 3).reshape(-1, self.tile_h, self.tile_w)
        return tiles[:n, :height, :width]


class _Atlas:
    """The GL targets for one layout: depth atlas, error image with its mip chain, readback."""

    def __init__(self, ctx: moderngl.Context, layout: AtlasLayout) -> None:
        self.layout = layout
        size = layout.size
        self.depth = ctx.depth_texture(size)
        self.depth.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.depth.compare_func = ""
        self.depth_fbo = ctx.framebuffer(depth_attachment=self.depth)
        self.error = ctx.texture(size, 1, dtype="f4")
        self.error_fbo = ctx.framebuffer(color_attachments=[self.error])
        s = 1 << layout.level
        self.reduced = np.empty((size[1] // s, size[0] // s), np.float32)

    def release(self) -> None:
        for obj in (self.depth_fbo, self.error_fbo, self.depth, self.error):
            obj.release()


class GLDepthRenderer(DepthRenderer):
    """DepthRenderer on moderngl/EGL; `batch` hypotheses per draw, one GL context each."""

    def __init__(self, camera: Camera, error_model: ErrorModel, batch: int = 256) -> None:
        super().__init__(camera, error_model)
        if batch < 1:
            raise ValueError(f"batch must be >= 1, got {batch}")
        self.batch = batch
        self.ctx = create_context()
        max_size = min(self.ctx.info["GL_MAX_TEXTURE_SIZE"], *self.ctx.info["GL_MAX_VIEWPORT_DIMS"])
        self._atlas = _Atlas(self.ctx, AtlasLayout.for_camera(camera, batch, max_size))
        self._single: _Atlas | None = None  # the naive baseline's one-tile target, made on use
        self._depth_prog = self.ctx.program(vertex_shader=_DEPTH_VS, fragment_shader=_DEPTH_FS)
        self._error_prog = self.ctx.program(vertex_shader=_FULLSCREEN_VS, fragment_shader=_ERROR_FS)
        self._fullscreen = self.ctx.vertex_array(self._error_prog, [])
        n, f = camera.near, camera.far
        self._depth_prog["focal"] = (camera.fx, camera.fy)
        self._depth_prog["centre"] = (camera.cx + 0.5, camera.cy + 0.5)
        self._depth_prog["image_size"] = (camera.width, camera.height)
        self._depth_prog["clip_z"] = ((f + n) / (f - n), -2.0 * f * n / (f - n))
        self._depth_prog["bones"] = 0
        self._error_prog["depth"] = 1
        self._error_prog["observed"] = 2
        self._error_prog["image_size"] = (camera.width, camera.height)
        # Window depth d = (1/n - 1/z) / (1/n - 1/f)  =>  z = A / (B - d).
        self._error_prog["linear_z"] = (1.0 / (1.0 / n - 1.0 / f), (1.0 / n) / (1.0 / n - 1.0 / f))
        self._error_prog["truncation"] = error_model.truncation_m
        self._error_prog["window"] = error_model.window
        self._observed = self.ctx.texture((camera.width, camera.height), 1, dtype="f4")
        self._observed.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._bones: moderngl.Texture | None = None
        self._mesh_objects: list = []
        self._vao: moderngl.VertexArray | None = None

    def set_mesh(self, mesh: SkinnedMesh) -> None:
        super().set_mesh(mesh)
        for obj in self._mesh_objects:
            obj.release()
        ctx = self.ctx
        self._bones = ctx.texture((3 * self._n_bones, self.batch), 4, dtype="f4")
        self._bones.filter = (moderngl.NEAREST, moderngl.NEAREST)
        buffers = [
            (ctx.buffer(np.ascontiguousarray(mesh.rest_vertices, np.float32)), "3f", "in_position"),
            (ctx.buffer(np.ascontiguousarray(mesh.bone_indices, np.int32)), "4i", "in_bones"),
            (ctx.buffer(np.ascontiguousarray(mesh.bone_weights, np.float32)), "4f", "in_weights"),
        ]
        index = ctx.buffer(np.ascontiguousarray(mesh.faces, np.int32))
        self._vao = ctx.vertex_array(
            self._depth_prog, buffers, index_buffer=index, index_element_size=4
        )
        self._mesh_objects = [self._vao, index, self._bones] + [b for b, _, _ in buffers]

    def set_observation(self, subject_depth: np.ndarray) -> None:
        super().set_observation(subject_depth)
        self._observed.write(self.observation)

    def errors(self, skin_matrices: np.ndarray) -> np.ndarray:
        m = self._checked(skin_matrices, need_observation=True)
        out = np.empty(len(m), np.float64)
        for start in range(0, len(m), self.batch):
            chunk = m[start : start + self.batch]
            out[start : start + len(chunk)] = self._score(self._atlas, chunk)
        return out

    def errors_naive(self, skin_matrices: np.ndarray) -> np.ndarray:
        """`errors` one hypothesis at a time (draw, error pass, full readback): the baseline."""
        m = self._checked(skin_matrices, need_observation=True)
        if self._single is None:
            self._single = _Atlas(self.ctx, AtlasLayout.for_camera(self.camera, 1, 1 << 30))
        return np.array([self._score(self._single, m[i : i + 1])[0] for i in range(len(m))])

    def render_depth(self, skin_matrices: np.ndarray) -> np.ndarray:
        m = self._checked(skin_matrices, need_observation=False)
        cam, layout = self.camera, self._atlas.layout
        out = np.empty((len(m), cam.height, cam.width), np.float32)
        w, h = layout.size
        for start in range(0, len(m), self.batch):
            chunk = m[start : start + self.batch]
            self._draw(self._atlas, chunk)
            d = np.frombuffer(self._atlas.depth.read(), np.float32).reshape(h, w)
            d = layout.cut_tiles(d, len(chunk), cam.width, cam.height)
            n, f = cam.near, cam.far
            with np.errstate(divide="ignore"):
                z = 1.0 / (1.0 / n - d * (1.0 / n - 1.0 / f))
            out[start : start + len(chunk)] = np.where(d < 1.0, z, 0.0)
        return out

    def close(self) -> None:
        self.ctx.release()

    def _draw(self, atlas: _Atlas, m: np.ndarray) -> None:
        """Depth-render hypotheses m (n <= tiles, B, 4, 4) into atlas' tiles 0..n-1."""
        layout = atlas.layout
        rows = np.ascontiguousarray(m[:, : self._n_bones, :3, :])
        self._bones.write(rows, viewport=(0, 0, 3 * self._n_bones, len(m)))
        self._bones.use(0)
        prog = self._depth_prog
        prog["tile_size"] = (layout.tile_w, layout.tile_h)
        prog["tile_cols"] = layout.cols
        prog["atlas_size"] = layout.size
        atlas.depth_fbo.use()
        atlas.depth_fbo.clear(depth=1.0)
        self.ctx.enable_only(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self.ctx.front_face = "cw"  # outward CCW faces look clockwise with y down
        self._vao.render(moderngl.TRIANGLES, instances=len(m))

    def _score(self, atlas: _Atlas, m: np.ndarray) -> np.ndarray:
        """Error sums of hypotheses m (n <= tiles): draw, error pass, mip-reduce, read."""
        self._draw(atlas, m)
        layout = atlas.layout
        atlas.error_fbo.use()
        self.ctx.enable_only(moderngl.NOTHING)
        atlas.depth.use(1)
        self._observed.use(2)
        self._error_prog["tile_size"] = (layout.tile_w, layout.tile_h)
        self._fullscreen.render(moderngl.TRIANGLES, vertices=3)
        if layout.level:
            atlas.error.build_mipmaps(0, layout.level)
        atlas.error.read_into(atlas.reduced, level=layout.level)
        return layout.tile_sums(atlas.reduced, len(m))
