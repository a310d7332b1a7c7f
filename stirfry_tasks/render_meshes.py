"""Visual meshes sized for the cameras that draw them.

The CPU renderer (SAPIEN on lavapipe) spends a 96² top-camera frame on vertex work: it transforms and sets up
every triangle it is given, though a food piece covers two or three pixels and a Panda link a few hundred.
Drawn at full detail, the Panda's visual meshes hold 12-22 k triangles per link and SAPIEN's sphere 960 per
piece: at 300 pieces, 440 k triangles for a 9216-pixel image (`benchmarks/camera_profile.py`). The suite draws
instead:

- each Panda visual mesh decimated to `ARM_FACES_KEPT` of its faces (quadric decimation, trimesh with
  fast-simplification, after merging the vertices the glTF export split at seams), with its materials;
- each food piece as an icosphere of `PIECE_SPHERE_SUBDIVISIONS` subdivisions (an icosahedron, 20 triangles),
  scaled so its surface area is the sphere's: a convex body's mean silhouette is a quarter of its surface
  (Cauchy's formula), so the piece covers on average the pixels the sphere would, where the inscribed
  icosahedron covers 24 % fewer and moved the camera's displacement by up to 0.018.

Collision shapes are untouched: the physics, and every state and force, are the same. The images differ from
the full-detail ones at the pieces' edges and on the arm links' shading, within the tolerance
`tests/test_vision.py` states, and the camera's measurements stay within `benchmarks/vision_accuracy.py`'s goal.
The meshes are generated once into the cache (`stirfry_tasks.files.CACHE`), atomically, named by a digest of
their source and settings. `STIRFRY_VISUALS=full` draws every scene at full detail, as before 52d11dc (a run
started then, a baseline for a benchmark).

The renderer itself is kept for the process (`keep_renderer`): SAPIEN frees its shared rendering resources with
the last render system alive, and the next scene's first frame makes them again, 10-12 s of lavapipe's time.
Every episode that builds its env anew paid that (`TaskRollout` closes its env after each one);
`STIRFRY_RENDERER=per_scene` makes them again for each scene, as before (a baseline for a benchmark).

lavapipe draws each frame in the thread that asks for it (`LP_NUM_THREADS=0`, set here unless the user set it;
Mesa reads it when SAPIEN makes its render device, after this import). A 96² frame is too little work to split
among rasteriser threads: with Mesa's default, one per core, their hand-offs cost more than they share, and on
2 cores a 96² frame took 1.28x as long (`benchmarks/camera_profile.py`). The images are the same bit for bit.

SAPIEN's default shader lights a surface by an environment map too, the split-sum way: the map's colour times
a BRDF lookup table's terms. On a process's first frame SAPIEN integrates that table, 512², on the render
device: 7 s of lavapipe's time in the calling thread, in every process that draws (each worker, each command).
The suite's scenes have no environment map, so the map's colour is zero and the table's terms are multiplied by
it: `skip_brdf_table` gives each camera a 1x1 zero table instead, and the images are the same bit for bit
(tested). `STIRFRY_BRDF_LUT=sapien` lets SAPIEN integrate its own (a benchmark's baseline).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np

from .files import CACHE, atomic_write

ARM_FACES_KEPT = 0.10           # share of each Panda visual mesh's faces the cameras draw
PIECE_SPHERE_SUBDIVISIONS = 0   # a food piece's visual sphere: icosphere, 20 * 4**n triangles, area-matched
VISUALS = os.environ.get("STIRFRY_VISUALS", "low")  # "full": every scene at full detail (the images before 52d11dc)
if VISUALS not in ("low", "full"):
    raise ValueError(f"STIRFRY_VISUALS={VISUALS!r}: use 'low' (the default: the meshes sized for the cameras) or 'full' "
                     "(the Panda's own meshes and SAPIEN's sphere, the images of results made before 52d11dc)")
VISUAL_MESHES = ("full detail: the Panda's own visual meshes, SAPIEN's sphere" if VISUALS == "full" else
                 f"Panda visual meshes at {ARM_FACES_KEPT:.0%} of their faces, pieces as area-matched icospheres "
                 f"of {PIECE_SPHERE_SUBDIVISIONS} subdivisions")  # what results files record of the images they were fed
_drawn = (dict(full_arms=True, piece_subdivisions=None, piece_area_matched=True) if VISUALS == "full" else
          dict(full_arms=False, piece_subdivisions=PIECE_SPHERE_SUBDIVISIONS, piece_area_matched=True))  # scenes built now
RENDERER = os.environ.get("STIRFRY_RENDERER", "kept")  # "per_scene": the renderer's resources made for each scene
if RENDERER not in ("kept", "per_scene"):
    raise ValueError(f"STIRFRY_RENDERER={RENDERER!r}: use 'kept' (the default: one renderer for the process) or "
                     "'per_scene' (its resources made again for each scene, the cost before; a benchmark's baseline)")
RASTERISER_THREADS = os.environ.setdefault("LP_NUM_THREADS", "0")  # lavapipe's: "0" draws in the calling thread
_kept_render_systems: dict[str, object] = {}  # render device name -> an empty render system that outlives the scenes
BRDF_LUT = os.environ.get("STIRFRY_BRDF_LUT", "skipped")
if BRDF_LUT not in ("skipped", "sapien"):
    raise ValueError(f"STIRFRY_BRDF_LUT={BRDF_LUT!r}: use 'skipped' (the default: a zero table where no environment map "
                     "lights the scene) or 'sapien' (SAPIEN integrates its own on the first frame; a benchmark's baseline)")
_zero_brdf_table = None  # the 1x1 zero BRDF lookup table every camera of the process shares


def keep_renderer(device) -> None:
    """Keep SAPIEN's renderer for `device` (a `sapien.Device` that can render) alive for the rest of the process:
    an empty render system of its own holds the resources every scene's cameras share, so a scene built after
    the others are gone does not make them again. Nothing under `STIRFRY_RENDERER=per_scene`."""
    if RENDERER == "kept" and device.name not in _kept_render_systems:
        import sapien

        _kept_render_systems[device.name] = sapien.render.RenderSystem(device)


def skip_brdf_table(render_system) -> None:
    """Gives every camera of `render_system` (a `sapien.render.RenderSystem` on the CPU renderer) a zero BRDF
    lookup table, so that SAPIEN does not integrate its own on the first frame, where no environment map lights
    the scene: the table's terms multiply the map's colour, zero without one. Nothing with an environment map, or
    under `STIRFRY_BRDF_LUT=sapien`."""
    global _zero_brdf_table
    if BRDF_LUT != "skipped" or render_system.get_cubemap() is not None:
        return
    import sapien

    if _zero_brdf_table is None:
        _zero_brdf_table = sapien.render.RenderTexture(np.zeros((1, 1, 2), np.float32), 2, "R32G32Sfloat")
    for camera in render_system.get_cameras():
        camera.set_texture("BRDFLUT", _zero_brdf_table)  # svulkan2's name for the default shader's samplerBRDFLUT


@contextmanager
def detail(full_arms: bool = False, piece_subdivisions: int | None = PIECE_SPHERE_SUBDIVISIONS,
           piece_area_matched: bool = True) -> Iterator[None]:
    """Scenes built inside draw the Panda's own meshes if `full_arms`, and the pieces as icospheres of
    `piece_subdivisions` (None: SAPIEN's 960-triangle sphere), area-matched or, if not `piece_area_matched`,
    inscribed in the sphere: the baseline and the ablations that the camera benchmark and the image test compare
    against."""
    before = dict(_drawn)
    _drawn.update(full_arms=full_arms, piece_subdivisions=piece_subdivisions, piece_area_matched=piece_area_matched)
    try:
        yield
    finally:
        _drawn.update(before)


def full_detail():
    """`detail` of the full-detail scene: the Panda's own meshes and SAPIEN's sphere."""
    return detail(full_arms=True, piece_subdivisions=None)


def drawn_full_arms() -> bool:
    """Whether scenes built now draw the Panda's own visual meshes (`detail`)."""
    return _drawn["full_arms"]


def _digest(*parts) -> str:
    versions = [importlib.metadata.version(p) for p in ("trimesh", "fast-simplification")]
    return hashlib.sha256(repr((parts, versions)).encode()).hexdigest()[:12]


def decimated_visual(source: str | Path, faces_kept: float = ARM_FACES_KEPT) -> str:
    """The path of `source` (a glTF binary visual mesh) with each of its meshes decimated to `faces_kept` of
    its faces (at least 12), materials and scene graph kept; made once into the cache. `source` itself under
    `full_detail()` (`detail(full_arms=True)`)."""
    source = Path(source)
    if drawn_full_arms():
        return str(source)
    path = CACHE / "meshes" / f"{source.stem}_{_digest(source.read_bytes(), faces_kept)}.glb"
    if not path.exists():
        import trimesh
        from trimesh.visual import TextureVisuals

        scene = trimesh.load(source, force="scene")
        for name, mesh in list(scene.geometry.items()):
            target = max(12, int(len(mesh.faces) * faces_kept))
            if target >= len(mesh.faces):
                continue
            merged = mesh.copy()
            # glTF splits vertices at every normal seam; unmerged, the decimation tears the surface apart
            merged.merge_vertices(merge_tex=True, merge_norm=True)
            simple = merged.simplify_quadric_decimation(face_count=target)
            simple.visual = TextureVisuals(material=mesh.visual.material)
            scene.geometry[name] = simple
        atomic_write(path, scene.export(file_type="glb"))
    return str(path)


def piece_sphere() -> str | None:
    """The path of an icosphere (`PIECE_SPHERE_SUBDIVISIONS`, or what `detail` sets) with vertex normals and the
    surface area of the unit sphere (or inscribed in it: `detail(piece_area_matched=False)`), for the food pieces'
    visuals, scaled to each piece's radius; made once into the cache. None (SAPIEN's sphere) under `full_detail()`."""
    subdivisions, area_matched = _drawn["piece_subdivisions"], _drawn["piece_area_matched"]
    if subdivisions is None:
        return None
    path = CACHE / "meshes" / f"piece_sphere_{_digest(subdivisions, area_matched)}.obj"
    if not path.exists():
        import trimesh

        sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
        if area_matched:
            sphere.apply_scale(float(np.sqrt(4 * np.pi / sphere.area)))
        atomic_write(path, trimesh.exchange.obj.export_obj(sphere, include_normals=True, include_texture=False))
    return str(path)
