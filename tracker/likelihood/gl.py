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
   1/z interpolation; it is turned back into z where it is read. Back faces are culled (the
   mesh is closed; culling saves ~25% of the draw); the reference does not cull, so the two can
   differ only where the near plane cuts a mesh open.
3. One error pass over the atlas: each fragment sums the `ErrorModel` error of a BLOCK x BLOCK
   block of one tile (tiles are padded to whole blocks; padding adds nothing) against the
   observed subject depth, one W x H texture shared by every tile.
4. The block sums (22 x 18 per tile at 176 x 144) are read back and added per tile on the CPU.

Tiles cover only the batch's region (see `Region`): the pixels the drawn faces can reach in
any hypothesis of the batch, found from each bone's box of rest-pose vertices. Outside it every
hypothesis renders what the still parts render, so that part of the error is the same for all
and is summed once, by one pass over the still image that leaves the region out. A forearm
move at 3 m then scores ~1,500 pixels per hypothesis instead of 25,344.

Fusing the reduction into the error pass beat a per-pixel error image reduced with
glGenerateMipmap: on llvmpipe with the 3,000-triangle body at 176 x 144 the error pass plus
mipmaps cost ~370 us per hypothesis, the fused pass ~85 us, and mip levels after the block sums
saved nothing (reading the block sums costs ~1 us per hypothesis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import moderngl
import numpy as np

from tracker.io.recording import Intrinsics
from tracker.likelihood.render import FAR_M, NEAR_M, DepthRenderer, ErrorModel, OpenGLUnavailable
from tracker.model.skin import SkinnedMesh

GL_VERSION = 330
BLOCK = 8  # pixels per side summed by one error-pass fragment; 4 and 16 measured slower

_DEPTH_VS = """
#version 330
#define SNAP 256.0
uniform sampler2D bones;   // texel (3 b + r, h): row r of bone b's skinning matrix, hypothesis h
uniform vec2 focal;        // fx, fy
uniform vec2 centre;       // cx + 0.5, cy + 0.5: window coordinates of the optical axis
uniform vec2 region_start; // where the image region each tile holds starts, pixels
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
    // Window position origin - region_start + centre + focal * x.xy / z, in clip coordinates
    // (times w = z). In front of the camera the image position is first rounded to the 1/256
    // pixel grid the rasteriser rounds to, so that float error from the tile's offset cannot
    // tip the rasteriser's own rounding: a pose covers the same pixels in every tile, where
    // without it one tile in six or so gained or lost a silhouette pixel.
    vec2 xy;
    if (x.z > 1e-4) {
        vec2 image_px = (floor((centre + focal * x.xy / x.z) * SNAP + 0.5)) / SNAP;
        xy = (2.0 * (origin - region_start + image_px) / atlas_size - 1.0) * x.z;
    } else {
        xy = (2.0 * (origin - region_start + centre) / atlas_size - 1.0) * x.z
             + 2.0 * focal / atlas_size * x.xy;
    }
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
// BLOCK (pixels per side summed by one fragment) and WINDOW (ErrorModel.window) are #defined.
uniform sampler2D depth;     // the atlas' window depth, 1 = nothing drawn
uniform sampler2D still;     // W x H window depth of the parts no hypothesis moves, 1 = none
uniform sampler2D observed;  // W x H: r subject depth z, metres, 0 = not subject; g the surface
                             // that may hide the body there (ErrorModel): z > 0, -z floor, 0 none
uniform float contact;
uniform ivec2 image_size;
uniform ivec2 offset;        // where the region (what each tile holds) starts in the image
uniform ivec2 region_size;
uniform ivec2 tile_size;     // the region padded to whole blocks
uniform int tile_cols;
uniform int tiles_used;
uniform vec2 linear_z;       // z = linear_z.x / (linear_z.y - d): window depth d back to z
uniform float truncation;

out float error;

// The nearer of the tile's drawing and the still parts: what one draw of the whole body gives.
// Region pixel `local` of the tile at `origin`; outside the region the tile drew nothing.
float rendered_z(ivec2 origin, ivec2 local) {
    float d = texelFetch(still, offset + local, 0).r;
    if (all(greaterThanEqual(local, ivec2(0))) && all(lessThan(local, region_size))) {
        d = min(d, texelFetch(depth, origin + local, 0).r);
    }
    return d < 1.0 ? linear_z.x / (linear_z.y - d) : 0.0;
}

// ErrorModel's per-pixel error at region pixel `local` of the tile starting at `origin`.
float pixel_error(ivec2 origin, ivec2 local) {
    vec2 obs = texelFetch(observed, offset + local, 0).rg;
    float zm = obs.r;
    float zr = rendered_z(origin, local);
    if (zr > 0.0 && zm > 0.0) {
        float d = abs(zr - zm);
#if WINDOW > 0
        for (int dy = -WINDOW; dy <= WINDOW; ++dy) {
            for (int dx = -WINDOW; dx <= WINDOW; ++dx) {
                ivec2 q = local + ivec2(dx, dy);
                ivec2 p = offset + q;
                if (all(greaterThanEqual(p, ivec2(0))) && all(lessThan(p, image_size))) {
                    float zq = rendered_z(origin, q);
                    if (zq > 0.0) d = min(d, abs(zq - zm));
                }
            }
        }
#endif
        return min(d, truncation);
    }
    if (zr > 0.0) {
        float zs = obs.g;
        bool hidden = (zs > 0.0 && zr > zs - contact) || (zs < 0.0 && abs(zr + zs) < contact);
        return hidden ? 0.0 : truncation;
    }
    return zm > 0.0 ? truncation : 0.0;
}

void main() {
    ivec2 block = ivec2(gl_FragCoord.xy) * BLOCK;  // tiles are whole blocks
    ivec2 tile = block / tile_size;
    float sum = 0.0;
    if (tile.y * tile_cols + tile.x < tiles_used) {
        ivec2 origin = tile * tile_size;
        ivec2 first = block - origin;
        ivec2 last = min(first + BLOCK, region_size);  // tile padding adds nothing
        for (int y = first.y; y < last.y; ++y) {
            for (int x = first.x; x < last.x; ++x) {
                sum += pixel_error(origin, ivec2(x, y));
            }
        }
    }
    error = sum;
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


def summed_area(image: np.ndarray, dtype: type[np.number]) -> np.ndarray:
    """(H, W) image -> (H + 1, W + 1) sums of the pixels above and left of each pixel corner."""
    table = np.zeros((image.shape[0] + 1, image.shape[1] + 1), dtype)
    table[1:, 1:] = image.cumsum(0, dtype=dtype).cumsum(1)
    return table


def outside_sum(table: np.ndarray, region: Region) -> float:
    """The sum over the image outside `region`, from its summed-area table (all of it when the
    region is empty: every drawn face out of view)."""
    if region.empty:
        return float(table[-1, -1])
    x0, y0, x1, y1 = region.x, region.y, region.x + region.w, region.y + region.h
    return float(table[-1, -1] - (table[y1, x1] - table[y0, x1] - table[y1, x0] + table[y0, x0]))


@dataclass(frozen=True)
class Region:
    """An image rectangle, pixels [x, x + w) x [y, y + h): what each tile of a batch holds."""

    x: int
    y: int
    w: int
    h: int

    @classmethod
    def whole(cls, camera: Intrinsics) -> Region:
        return cls(0, 0, camera.width, camera.height)

    @property
    def empty(self) -> bool:
        return self.w <= 0 or self.h <= 0


@dataclass(frozen=True)
class AtlasLayout:
    """Where each hypothesis' tile lies in the atlas, and the error pass' block size."""

    tile_w: int
    tile_h: int
    cols: int
    rows: int
    block: int

    @classmethod
    def for_camera(cls, camera: Intrinsics, tiles: int, max_size: int, block: int) -> AtlasLayout:
        """Tiles padded to whole blocks, cols x rows of them, about square."""
        tile_w = -(-camera.width // block) * block
        tile_h = -(-camera.height // block) * block
        cols = math.ceil(math.sqrt(tiles))
        rows = math.ceil(tiles / cols)
        if cols * tile_w > max_size or rows * tile_h > max_size:
            raise ValueError(
                f"a batch of {tiles} tiles of {tile_w}x{tile_h} exceeds the GL texture size "
                f"limit {max_size}; use a smaller batch"
            )
        return cls(tile_w, tile_h, cols, rows, block)

    def packing(self, region: Region) -> AtlasLayout:
        """The layout of as many region-sized tiles as fit this atlas' texture."""
        b = self.block
        tile_w, tile_h = -(-region.w // b) * b, -(-region.h // b) * b
        width, height = self.size
        return AtlasLayout(tile_w, tile_h, width // tile_w, height // tile_h, b)

    def first(self, n: int) -> AtlasLayout:
        """The smallest layout with these tiles that holds n of them: rows filled first."""
        cols = min(n, self.cols)
        return AtlasLayout(self.tile_w, self.tile_h, cols, -(-n // cols), self.block)

    @property
    def capacity(self) -> int:
        return self.cols * self.rows

    @property
    def size(self) -> tuple[int, int]:
        return self.cols * self.tile_w, self.rows * self.tile_h

    @property
    def sums_size(self) -> tuple[int, int]:
        return self.size[0] // self.block, self.size[1] // self.block

    def tile_sums(self, block_sums: np.ndarray, n: int) -> np.ndarray:
        """(rows x cols tiles) block sums -> (n,) float64 sums of the first n tiles."""
        b = self.block
        tiles = block_sums.reshape(self.rows, self.tile_h // b, self.cols, self.tile_w // b)
        return tiles.sum(axis=(1, 3), dtype=np.float64).reshape(-1)[:n]

    def cut_tiles(self, atlas: np.ndarray, n: int, width: int, height: int) -> np.ndarray:
        """(atlas_h, atlas_w) image -> (n, height, width) images of the first n tiles."""
        tiles = atlas.reshape(self.rows, self.tile_h, self.cols, self.tile_w)
        tiles = tiles.transpose(0, 2, 1, 3).reshape(-1, self.tile_h, self.tile_w)
        return tiles[:n, :height, :width]


_K = 1.0 / NEAR_M - 1.0 / FAR_M
LINEAR_Z = (1.0 / _K, (1.0 / NEAR_M) / _K)
"""(A, B) with z = A / (B - d) for window depth d = (1/near - 1/z) / (1/near - 1/far)."""


class _Atlas:
    """The GL objects of one layout: depth atlas, block-sum target and its error program."""

    def __init__(
        self, ctx: moderngl.Context, camera: Intrinsics, model: ErrorModel, layout: AtlasLayout
    ) -> None:
        self.layout = layout
        self.depth = ctx.depth_texture(layout.size)
        self.depth.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.depth.compare_func = ""
        self.depth_fbo = ctx.framebuffer(depth_attachment=self.depth)
        self.sums = ctx.texture(layout.sums_size, 1, dtype="f4")
        self.sums_fbo = ctx.framebuffer(color_attachments=[self.sums])
        defines = f"#version 330\n#define BLOCK {layout.block}\n#define WINDOW {model.window}\n"
        prog = ctx.program(
            vertex_shader=_FULLSCREEN_VS,
            fragment_shader=_ERROR_FS.replace("#version 330\n", defines, 1),
        )
        prog["depth"] = 1
        prog["observed"] = 2
        prog["still"] = 3
        if "image_size" in prog:  # only the window reads it
            prog["image_size"] = (camera.width, camera.height)
        prog["linear_z"] = LINEAR_Z
        prog["truncation"] = model.truncation_m
        prog["contact"] = model.contact_m
        self.program = prog
        self.fullscreen = ctx.vertex_array(prog, [])

    def error_pass(self, target: moderngl.Framebuffer, layout: AtlasLayout, n: int,
                   region: Region) -> np.ndarray:
        """Sum the errors of the first n tiles of `layout` into `target`; read them back."""
        return layout.tile_sums(self.block_sums(target, layout, n, region), n)

    def block_sums(self, target: moderngl.Framebuffer, layout: AtlasLayout, n: int,
                   region: Region) -> np.ndarray:
        """The error pass' per-block sums (rows x cols blocks of the target)."""
        prog = self.program
        prog["offset"] = (region.x, region.y)
        prog["region_size"] = (region.w, region.h)
        prog["tile_size"] = (layout.tile_w, layout.tile_h)
        prog["tile_cols"] = layout.cols
        prog["tiles_used"] = n
        w, h = layout.sums_size
        target.viewport = (0, 0, w, h)
        target.use()
        self.fullscreen.render(moderngl.TRIANGLES, vertices=3)
        sums = np.empty((h, w), np.float32)
        target.read_into(sums, viewport=(0, 0, w, h), components=1, dtype="f4")
        return sums


class GLDepthRenderer(DepthRenderer):
    """DepthRenderer on moderngl/EGL; `batch` hypotheses per draw, one GL context each.

    Every call makes its own context current, so several renderers can live side by side.
    With `crop` (the default) tiles hold only the region a batch can change (see `Region`).
    """

    def __init__(self, camera: Intrinsics, error_model: ErrorModel, batch: int = 256,
                 crop: bool = True) -> None:
        super().__init__(camera, error_model)
        if batch < 1:
            raise ValueError(f"batch must be >= 1, got {batch}")
        self.batch = batch
        self.crop = crop
        self.ctx = create_context()
        try:
            with self.ctx:
                self._max_size = min(
                    self.ctx.info["GL_MAX_TEXTURE_SIZE"], *self.ctx.info["GL_MAX_VIEWPORT_DIMS"]
                )
                self._atlas = self._make_atlas(batch, BLOCK)
                self._depth_prog = self._make_depth_program()
                self._observed = self.ctx.texture((camera.width, camera.height), 2, dtype="f4")
                self._observed.filter = (moderngl.NEAREST, moderngl.NEAREST)
                self._still = self.ctx.depth_texture((camera.width, camera.height))
                self._still.filter = (moderngl.NEAREST, moderngl.NEAREST)
                self._still.compare_func = ""
                self._still_fbo = self.ctx.framebuffer(depth_attachment=self._still)
                self._still_fbo.clear(depth=1.0)
                self._still_key: tuple[frozenset[int], bytes] | None = None  # what it holds
                # The still image's per-pixel errors (one pixel per block), summed-area table of
                # them while the still image and the observation stay.
                self._pixels = self._make_atlas(1, 1)
                self._still_table: np.ndarray | None = None
        except Exception:  # e.g. a batch too big for the GPU: give the context back
            self.ctx.release()
            raise
        self._single: _Atlas | None = None  # the naive baseline's one-tile target, made on use
        self._bones: moderngl.Texture | None = None
        self._mesh_objects: list[moderngl.Buffer | moderngl.Texture | moderngl.VertexArray] = []
        self._vao: moderngl.VertexArray | None = None
        self._attributes: list[tuple[moderngl.Buffer, str, str]] = []
        self._splits: dict[frozenset[int], tuple[moderngl.VertexArray, moderngl.VertexArray] | None] = {}
        self._boxes: dict[frozenset[int] | None, tuple[np.ndarray, np.ndarray]] = {}
        self._still_bone_sets: dict[frozenset[int], np.ndarray] = {}
        self._subject_counts = np.zeros((camera.height + 1, camera.width + 1), np.int64)

    def _make_depth_program(self) -> moderngl.Program:
        cam = self.camera
        n, f = NEAR_M, FAR_M
        prog = self.ctx.program(vertex_shader=_DEPTH_VS, fragment_shader=_DEPTH_FS)
        prog["focal"] = (cam.fx, cam.fy)
        prog["clip_z"] = ((f + n) / (f - n), -2.0 * f * n / (f - n))
        prog["bones"] = 0
        return prog

    def _make_atlas(self, tiles: int, block: int) -> _Atlas:
        layout = AtlasLayout.for_camera(self.camera, tiles, self._max_size, block)
        return _Atlas(self.ctx, self.camera, self.error_model, layout)

    def set_mesh(self, mesh: SkinnedMesh) -> None:
        super().set_mesh(mesh)
        with self.ctx:
            for obj in self._mesh_objects:
                obj.release()
            ctx = self.ctx
            self._bones = ctx.texture((3 * self._n_bones, self.batch), 4, dtype="f4")
            self._bones.filter = (moderngl.NEAREST, moderngl.NEAREST)
            vertices = ctx.buffer(np.ascontiguousarray(mesh.rest_vertices, np.float32))
            bones = ctx.buffer(np.ascontiguousarray(mesh.bone_indices, np.int32))
            weights = ctx.buffer(np.ascontiguousarray(mesh.bone_weights, np.float32))
            self._attributes = [
                (vertices, "3f", "in_position"),
                (bones, "4i", "in_bones"),
                (weights, "4f", "in_weights"),
            ]
            self._mesh_objects = [vertices, bones, weights, self._bones]
            self._vao = self._faces_vao(mesh.faces)
            self._splits = {}
            self._boxes = {}
            self._still_bone_sets = {}
            self._clear_still()

    def _faces_vao(self, faces: np.ndarray) -> moderngl.VertexArray:
        """A vertex array drawing these faces of the current mesh (kept until the next mesh)."""
        index = self.ctx.buffer(np.ascontiguousarray(faces, np.int32))
        vao = self.ctx.vertex_array(self._depth_prog, self._attributes, index_buffer=index,
                                    index_element_size=4)
        self._mesh_objects += [vao, index]
        return vao

    def _moving_faces(self, moving: frozenset[int]) -> np.ndarray:
        """Mask of the faces that move with these bones: any vertex with weight on one."""
        mesh = self.mesh
        on_moving = np.isin(mesh.bone_indices, list(moving)) & (mesh.bone_weights > 0)
        return on_moving.any(axis=1)[mesh.faces].any(axis=1)

    def _split(self, moving: frozenset[int]) -> tuple[moderngl.VertexArray, moderngl.VertexArray] | None:
        """(moving faces, still faces) for a set of moving bones. None when every face moves."""
        if moving not in self._splits:
            face_moves = self._moving_faces(moving)
            if face_moves.all():
                self._splits[moving] = None
            else:
                faces = self.mesh.faces
                self._splits[moving] = (self._faces_vao(faces[face_moves]),
                                        self._faces_vao(faces[~face_moves]))
        return self._splits[moving]

    def _still_bones(self, moving: frozenset[int]) -> np.ndarray:
        """Indices of the bones outside `moving` (cached per set: asked once per batch)."""
        if moving not in self._still_bone_sets:
            self._still_bone_sets[moving] = np.array([b for b in range(self._n_bones) if b not in moving])
        return self._still_bone_sets[moving]

    def _bone_boxes(self, moving: frozenset[int] | None) -> tuple[np.ndarray, np.ndarray]:
        """(bones K, K x 8 x 4 corners): for each bone with weight on a vertex of the drawn
        faces (all faces: None), the corners of the rest-pose box of those vertices.

        A skinned vertex is a weighted mean of its bones' transforms of its rest position, so it
        lies in the convex hull of the transformed boxes: their corners bound where it can go.
        """
        if moving not in self._boxes:
            mesh = self.mesh
            faces = mesh.faces if moving is None else mesh.faces[self._moving_faces(moving)]
            vertices = np.unique(faces)
            bones, corners = [], []
            for k in np.unique(mesh.bone_indices[vertices][mesh.bone_weights[vertices] > 0]):
                on_k = ((mesh.bone_indices[vertices] == k) & (mesh.bone_weights[vertices] > 0)).any(1)
                p = mesh.rest_vertices[vertices[on_k]]
                lo, hi = p.min(axis=0), p.max(axis=0)
                box = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                                for z in (lo[2], hi[2])])
                bones.append(int(k))
                corners.append(box)
            self._boxes[moving] = (np.array(bones, np.int64), np.array(corners))
        return self._boxes[moving]

    def region(self, skin_matrices: np.ndarray, moving: frozenset[int] | None = None) -> Region:
        """The image pixels whose error the drawn faces (those of `moving`, or all) can change
        in any of these poses: their projected bounds, widened by the error window."""
        cam = self.camera
        whole = Region.whole(cam)
        if not self.crop:
            return whole
        bones, corners = self._bone_boxes(moving)
        x = np.einsum("nkij,kcj->nkci", skin_matrices[:, bones, :3, :].astype(np.float64), corners)
        z = x[..., 2]
        if z.min() <= NEAR_M:  # the near plane cuts some face: keep the whole image
            return whole
        u = cam.fx * x[..., 0] / z + cam.cx
        v = cam.fy * x[..., 1] / z + cam.cy
        pad = 1 + self.error_model.window  # pixel centres are at integers; then the window
        x0 = max(0, math.floor(u.min()) - pad)
        y0 = max(0, math.floor(v.min()) - pad)
        x1 = min(cam.width, math.ceil(u.max()) + pad + 1)
        y1 = min(cam.height, math.ceil(v.max()) + pad + 1)
        return Region(x0, y0, x1 - x0, y1 - y0)

    def set_observation(self, subject_depth: np.ndarray, surface: np.ndarray | None = None) -> None:
        super().set_observation(subject_depth, surface)
        with self.ctx:
            self._observed.write(np.ascontiguousarray(np.stack([self.observation, self.surface], -1)))
        self._still_table = None
        self._subject_counts = summed_area(self.observation > 0, np.int64)  # in any rectangle

    def errors(self, skin_matrices: np.ndarray) -> np.ndarray:
        m = self._checked(skin_matrices, need_observation=True)
        with self.ctx:
            return self._whole_body_errors(m)

    def errors_moving(
        self, skin_matrices: np.ndarray, base: np.ndarray, moving: frozenset[int]
    ) -> np.ndarray:
        """The faces no hypothesis moves are drawn once, in `base`; per hypothesis only the
        moving ones, and the error pass takes the nearer of the two depths.

        The error outside the batch's region is the same for every hypothesis: one pass over
        the still image sums it. (Deriving it from the base pose's own earlier score instead
        would save that pass, but the base's pixels on an exact triangle edge can fall either
        way at another tile offset, and the search would then carry that pixel from step to
        step: tens of nats over one climb.)
        """
        m = self._checked(skin_matrices, need_observation=True)
        moving = frozenset(moving)
        with self.ctx:
            split = self._split(moving)
            if split is None:
                return self._whole_body_errors(m)
            moving_vao, still_vao = split
            self._draw_still(self._checked(base[None], need_observation=False), still_vao, moving)
            region = self.region(m, moving)
            out = self._score_batches(m, moving_vao, region)
            return out if region == Region.whole(self.camera) else out + self._still_outside(region)

    def _whole_body_errors(self, m: np.ndarray) -> np.ndarray:
        """Every face drawn per hypothesis: nothing still, and only subject pixels outside."""
        self._clear_still()
        region = self.region(m)
        return self._score_batches(m, self._vao, region) + self._unexplained_outside(region)

    def _unexplained_outside(self, region: Region) -> float:
        """Error outside `region` with nothing drawn there: the truncation per subject pixel."""
        return outside_sum(self._subject_counts, region) * self.error_model.truncation_m

    def _still_outside(self, region: Region) -> float:
        """Error of the still image outside `region`, from a summed-area table of its per-pixel
        errors: one whole-image pass per still image, which a search step's batches share (about
        four batches per still image while tracking)."""
        if self._still_table is None:
            self._still.use(1)
            self._observed.use(2)
            self._still.use(3)
            self.ctx.enable_only(moderngl.NOTHING)
            pixels = self._pixels
            errors = pixels.block_sums(pixels.sums_fbo, pixels.layout, 1, Region.whole(self.camera))
            self._still_table = summed_area(errors, np.float64)
        return outside_sum(self._still_table, region)

    def _score_batches(self, m: np.ndarray, vao: moderngl.VertexArray, region: Region) -> np.ndarray:
        """Error sums of the hypotheses inside `region` (tiles of the region's size)."""
        if region.empty:
            return np.zeros(len(m))
        atlas = self._atlas
        out = np.empty(len(m), np.float64)
        packing = atlas.layout.packing(region)
        chunk = min(self.batch, packing.capacity)
        for start in range(0, len(m), chunk):
            part = m[start : start + chunk]
            out[start : start + len(part)] = self._score(atlas, part, vao, packing.first(len(part)),
                                                         region)
        return out

    def _clear_still(self) -> None:
        if self._still_key is not None:
            self._still_fbo.clear(depth=1.0)
            self._still_key = None
            self._still_table = None

    def _set_tiles(self, layout: AtlasLayout, atlas_size: tuple[int, int], region: Region) -> None:
        """Point the depth program at `layout`'s tiles, each holding `region` of the image."""
        prog = self._depth_prog
        cam = self.camera
        prog["centre"] = (cam.cx + 0.5, cam.cy + 0.5)
        prog["region_start"] = (region.x, region.y)
        prog["image_size"] = (region.w, region.h)
        prog["tile_size"] = (layout.tile_w, layout.tile_h)
        prog["tile_cols"] = layout.cols
        prog["atlas_size"] = atlas_size

    def _draw_still(self, base: np.ndarray, vao: moderngl.VertexArray, moving: frozenset[int]) -> None:
        """Depth-render the still faces in the base pose into the W x H still target, unless
        it holds them already: they depend only on the bones outside `moving` (a search step's
        fine grid after its coarse one, with the base changed only in the step's parts)."""
        key = (moving, base[0, self._still_bones(moving)].tobytes())
        if key == self._still_key:
            return
        cam = self.camera
        self._upload_bones(base)
        whole = Region.whole(cam)
        self._set_tiles(AtlasLayout(cam.width, cam.height, 1, 1, 1), (cam.width, cam.height), whole)
        self._still_fbo.use()
        self._still_fbo.clear(depth=1.0)
        self._still_key = key
        self._still_table = None
        self.ctx.enable_only(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self.ctx.front_face = "cw"
        vao.render(moderngl.TRIANGLES, instances=1)

    def _upload_bones(self, m: np.ndarray) -> None:
        rows = np.ascontiguousarray(m[:, : self._n_bones, :3, :])
        self._bones.write(rows, viewport=(0, 0, 3 * self._n_bones, len(m)))
        self._bones.use(0)

    def errors_naive(self, skin_matrices: np.ndarray) -> np.ndarray:
        """`errors` one hypothesis at a time (draw, error pass, full readback): the baseline."""
        m = self._checked(skin_matrices, need_observation=True)
        with self.ctx:
            if self._single is None:
                self._single = self._make_atlas(1, 1)
            self._clear_still()
            whole, layout = Region.whole(self.camera), self._single.layout
            return np.array([self._score(self._single, m[i : i + 1], self._vao, layout, whole)[0]
                             for i in range(len(m))])

    def render_depth(self, skin_matrices: np.ndarray) -> np.ndarray:
        m = self._checked(skin_matrices, need_observation=False)
        cam, atlas = self.camera, self._atlas
        out = np.empty((len(m), cam.height, cam.width), np.float32)
        a, b = LINEAR_Z
        with self.ctx:
            for start in range(0, len(m), self.batch):
                chunk = m[start : start + self.batch]
                layout = atlas.layout.first(len(chunk))
                self._draw(atlas, chunk, self._vao, layout, Region.whole(cam))
                w, h = layout.size  # read back only the tiles drawn, not the whole atlas
                raw = atlas.depth_fbo.read(viewport=(0, 0, w, h), components=1, attachment=-1, dtype="f4")
                d = np.frombuffer(raw, np.float32).reshape(h, w)
                d = layout.cut_tiles(d, len(chunk), cam.width, cam.height)
                with np.errstate(divide="ignore"):
                    out[start : start + len(chunk)] = np.where(d < 1.0, a / (b - d), 0.0)
        return out

    def close(self) -> None:
        """Release the GL context and everything made in it."""
        self.ctx.release()

    def _draw(self, atlas: _Atlas, m: np.ndarray, vao: moderngl.VertexArray, layout: AtlasLayout,
              region: Region) -> None:
        """Depth-render hypotheses m (n <= layout's tiles) into tiles 0..n-1, each `region`."""
        self._upload_bones(m)
        self._set_tiles(layout, atlas.layout.size, region)
        atlas.depth_fbo.use()
        w, h = layout.size
        atlas.depth_fbo.clear(depth=1.0, viewport=(0, 0, w, h))
        self.ctx.enable_only(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self.ctx.front_face = "cw"  # outward CCW faces look clockwise with y down
        vao.render(moderngl.TRIANGLES, instances=len(m))

    def _score(self, atlas: _Atlas, m: np.ndarray, vao: moderngl.VertexArray, layout: AtlasLayout,
               region: Region) -> np.ndarray:
        """Error sums of hypotheses m over `region`: draw, error pass, read block sums."""
        self._draw(atlas, m, vao, layout, region)
        self.ctx.enable_only(moderngl.NOTHING)
        atlas.depth.use(1)
        self._observed.use(2)
        self._still.use(3)
        return atlas.error_pass(atlas.sums_fbo, layout, len(m), region)
