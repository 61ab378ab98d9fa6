"""Mitsuba scenes: :func:`export_scene` writes a maps folder as a flat sample under a point light,
:func:`export_meshes` writes arbitrary meshes (the Blender add-on's path: plain dicts of NumPy arrays,
no bpy here), and :func:`render_scene` renders a scene folder to a PNG. Folders follow the -o rules
(docs/input_checks.md).
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from .. import formats, model, preview
from .plugin import PLUGIN_NAME, register
from .variants import _current_variant, _mitsuba, use_variant


SCENE_FILE = "scene.xml"


MAPS_SUBDIR = "maps"


def _xml_floats(values):
    return ", ".join(f"{float(v):.9g}" for v in np.ravel(values))


def _xml_matrix(matrix):
    return f'<matrix value="{" ".join(f"{float(v):.9g}" for v in np.ravel(matrix))}"/>'


def write_ply(path, positions, indices, uvs=None, normals=None):
    """Binary little-endian PLY of a triangle mesh (Mitsuba's ``ply`` shape reads it).

    positions: (n, 3); indices: (m, 3) int; uvs: (n, 2) or None; normals: (n, 3) or None.
    """
    positions = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
    indices = np.asarray(indices, dtype=np.int64).reshape(-1, 3)
    n = len(positions)
    if n == 0 or len(indices) == 0:
        raise formats.FormatError(f"{path}: mesh has no vertices or no triangles")
    if indices.min() < 0 or indices.max() >= n:
        raise formats.FormatError(f"{path}: triangle indices out of range 0..{n - 1}")
    columns = [("x", positions[:, 0]), ("y", positions[:, 1]), ("z", positions[:, 2])]
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float32).reshape(n, 3)
        columns += [("nx", normals[:, 0]), ("ny", normals[:, 1]), ("nz", normals[:, 2])]
    if uvs is not None:
        uvs = np.asarray(uvs, dtype=np.float32).reshape(n, 2)
        columns += [("u", uvs[:, 0]), ("v", uvs[:, 1])]
    for name, column in columns:
        if not np.isfinite(column).all():
            raise formats.FormatError(f"{path}: vertex property {name!r} has NaN or Inf values")
    vertex = np.empty(n, dtype=[(name, "<f4") for name, _ in columns])
    for name, column in columns:
        vertex[name] = column
    face = np.empty(len(indices), dtype=[("count", "u1"), ("index", "<i4", (3,))])
    face["count"] = 3
    face["index"] = indices
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    header += [f"property float {name}" for name, _ in columns]
    header += [f"element face {len(indices)}", "property list uchar int vertex_indices", "end_header"]
    with open(path, "wb") as out:
        out.write(("\n".join(header) + "\n").encode("ascii"))
        out.write(vertex.tobytes())
        out.write(face.tobytes())


def _texture_xml(name, file, texture_filter, wrap_mode="clamp"):
    return (f'<texture type="bitmap" name="{name}">'
            f'<string name="filename" value="{file}"/>'
            f'<boolean name="raw" value="true"/>'
            f'<string name="filter_type" value="{texture_filter}"/>'
            f'<string name="wrap_mode" value="{wrap_mode}"/></texture>')


def _bsdf_xml(bsdf_id, map_files, ior, coat_roughness, coat_weight, texture_filter, wrap_mode="clamp"):
    lines = [f'<bsdf type="{PLUGIN_NAME}" id="{bsdf_id}">']
    for name in formats.MAP_NAMES:
        lines.append("    " + _texture_xml(name, map_files[name], texture_filter, wrap_mode))
    lines.append(f'    <float name="ior" value="{float(ior):.9g}"/>')
    lines.append(f'    <float name="coat_roughness" value="{float(coat_roughness):.9g}"/>')
    lines.append(f'    <float name="coat_weight" value="{float(coat_weight):.9g}"/>')
    lines.append("</bsdf>")
    if "normal" in map_files:
        # The maps' normal map (docs/spec.md section 4: (n + 1) / 2, tangent space, OpenGL): Mitsuba's
        # normalmap takes its frame as the maps do (s = +U projected, t = n x s).
        lines = ([f'<bsdf type="normalmap" id="{bsdf_id}">',
                  "    " + _texture_xml("normalmap", map_files["normal"], texture_filter, wrap_mode)]
                 + ["    " + line.replace(f' id="{bsdf_id}"', "") for line in lines] + ["</bsdf>"])
    return "\n    ".join(lines)


def _camera_xml(camera, spp, resolution):
    """Sensor XML. camera: {"type": "orthographic", "matrix": 4x4, "half_size": [sx, sy]} or
    {"type": "perspective", "matrix": 4x4, "fov_deg": f} (matrix: camera-to-world in Blender's
    convention: the camera looks along its -Z with +Y up)."""
    # Mitsuba's camera looks along local +Z with +X to the left: flip X and Z of Blender's.
    to_world = np.asarray(camera["matrix"], dtype=np.float64) @ np.diag([-1.0, 1.0, -1.0, 1.0])
    width, height = (int(v) for v in resolution)
    if camera["type"] == "orthographic":
        sx, sy = camera["half_size"]
        # Mitsuba's orthographic film spans x in [-1, 1] and y in [-1/aspect, 1/aspect].
        to_world = to_world @ np.diag([float(sx), float(sy) * width / height, 1.0, 1.0])
        head = '<sensor type="orthographic">'
        fov = ""
    elif camera["type"] == "perspective":
        head = '<sensor type="perspective">'
        fov = (f'<float name="fov" value="{float(camera["fov_deg"]):.9g}"/>'
               f'<string name="fov_axis" value="{camera.get("fov_axis", "larger")}"/>')
    else:
        raise ValueError(f"camera type must be 'orthographic' or 'perspective', got {camera['type']!r}")
    return f"""{head}
        {fov}
        <float name="near_clip" value="{float(camera.get('near_clip', 1e-4)):.9g}"/>
        <float name="far_clip" value="{float(camera.get('far_clip', 1e3)):.9g}"/>
        <transform name="to_world">{_xml_matrix(to_world)}</transform>
        <sampler type="independent"><integer name="sample_count" value="{int(spp)}"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="{width}"/>
            <integer name="height" value="{height}"/>
            <rfilter type="box"/>
            <string name="pixel_format" value="rgb"/>
        </film>
    </sensor>"""


def _lights_xml(lights, environment):
    parts = []
    for light in lights:
        kind = light.get("type", "point")
        if kind == "point":
            parts.append(f'<emitter type="point"><point name="position" value="{_xml_floats(light["position"])}"/>'
                         f'<rgb name="intensity" value="{_xml_floats(light["intensity"])}"/></emitter>')
        elif kind == "directional":
            toward = np.asarray(light["direction"], dtype=np.float64)
            parts.append(f'<emitter type="directional"><vector name="direction" value="{_xml_floats(-toward)}"/>'
                         f'<rgb name="irradiance" value="{_xml_floats(light["irradiance"])}"/></emitter>')
        else:
            raise ValueError(f"light type must be 'point' or 'directional', got {kind!r}")
    env = np.broadcast_to(np.asarray(environment, dtype=np.float64), (3,))
    if np.any(env > 0):
        parts.append(f'<emitter type="constant"><rgb name="radiance" value="{_xml_floats(env)}"/></emitter>')
    return "\n    ".join(parts)


def _copy_maps(maps_dir, staging):
    """Check the maps folder (raises FormatError naming the file) and copy its four EXRs."""
    maps = formats.load_maps(maps_dir)
    # maps_dir may be the folder or its maps.json, as for every other command.
    json_path, doc, sources = formats.map_paths(maps_dir)
    target = staging / MAPS_SUBDIR
    target.mkdir()
    files = {}
    for name in formats.MAP_NAMES:
        shutil.copyfile(sources[name], target / f"{name}.exr")
        files[name] = f"{MAPS_SUBDIR}/{name}.exr"
    normal = doc.get("maps", {}).get("normal")
    if normal is not None and (json_path.parent / str(normal)).is_file() and not _flat(maps):
        shutil.copyfile(json_path.parent / str(normal), target / "normal.exr")
        files["normal"] = f"{MAPS_SUBDIR}/normal.exr"
    shutil.copyfile(json_path, target / "maps.json")
    return maps, files


def _flat(maps):
    """True where the maps have no normal map or a flat one ((0.5, 0.5, 1) everywhere)."""
    rgb = maps.extra.get("normal")
    return rgb is None or bool(np.all(np.asarray(rgb) == np.float32([0.5, 0.5, 1.0])))


def _write_scene_xml(path, shapes_xml, bsdf_xml, camera_xml, lights_xml, max_depth):
    path.write_text(f"""<?xml version="1.0" encoding="utf-8"?>
<!-- Written by woodscan (fitter.mitsuba). Load after fitter.mitsuba.register(). -->
<scene version="3.0.0">
    <integrator type="path"><integer name="max_depth" value="{int(max_depth)}"/></integrator>
    {camera_xml}
    {bsdf_xml}
    {shapes_xml}
    {lights_xml}
</scene>
""")


def default_light(maps, incidence_deg=60.0, azimuth_deg=0.0, distance_m=None, intensity=1.0):
    """A point light at the orbit's incidence (thesis, docs/spec.md: 60 degrees), like one LED of the rig."""
    size = max(maps.width, maps.height) * maps.pixel_pitch_m
    distance = distance_m or 10.0 * size
    theta, phi = np.radians(incidence_deg), np.radians(azimuth_deg)
    position = distance * np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    return {"type": "point", "position": position.tolist(),
            "intensity": np.broadcast_to(np.asarray(intensity, dtype=np.float64), (3,)).tolist()}


def export_scene(maps_dir, scene_dir, spp=64, light=None, environment=0.02, camera="orthographic",
                 resolution=None, coat_roughness=model.DEFAULT_COAT_ROUGHNESS,
                 coat_weight=model.DEFAULT_COAT_WEIGHT, texture_filter="bilinear", max_depth=3, force=False):
    """Write ``scene_dir/scene.xml``: the maps on a flat sample in the sample frame (docs/spec.md section 1),
    an overhead camera, a point light and a constant environment. Returns the scene path.

    light: {"type": "point", "position": [x, y, z] m, "intensity": [r, g, b]} or
    {"type": "directional", "direction": toward the light, "irradiance": rgb} (default: 60 deg
    incidence, :func:`default_light`); a :class:`formats.Light` is accepted too.
    environment: constant radiance (scalar or RGB), 0 for none. camera: "orthographic"
    (one pixel per texel, views along +z) or "perspective" (overhead at 2x the sample size).
    The EXRs are copied into ``scene_dir/maps`` and referenced by relative path; the folder
    is written atomically. Bad maps raise FormatError naming the file.
    """
    with formats.atomic_folder(scene_dir, [maps_dir], force) as staging:
        maps, files = _copy_maps(maps_dir, staging)
        half_x = 0.5 * maps.width * maps.pixel_pitch_m
        half_y = 0.5 * maps.height * maps.pixel_pitch_m
        # Flat sample: x right, y up, z the normal (docs/spec.md section 1); image row 0 at v = 0
        # (Mitsuba's bitmap lookup), so the top edge of the sample has v = 0.
        positions = np.array([[-half_x, -half_y, 0], [half_x, -half_y, 0], [half_x, half_y, 0], [-half_x, half_y, 0]])
        uvs = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], dtype=np.float64)
        normals = np.tile([0.0, 0.0, 1.0], (4, 1))
        write_ply(staging / "sample.ply", positions, [[0, 1, 2], [0, 2, 3]], uvs, normals)
        shapes = ('<shape type="ply" id="sample"><string name="filename" value="sample.ply"/>'
                  '<boolean name="face_normals" value="false"/><ref id="wood"/></shape>')
        if resolution is None:
            resolution = (maps.width, maps.height)
        if camera == "orthographic":
            cam = {"type": "orthographic", "matrix": _translation([0, 0, 4 * max(half_x, half_y)]),
                   "half_size": [half_x, half_y]}
        elif camera == "perspective":
            distance = 4.0 * max(half_x, half_y)
            fov = np.degrees(2 * np.arctan(max(half_x, half_y) / distance)) * 1.1
            cam = {"type": "perspective", "matrix": _translation([0, 0, distance]), "fov_deg": fov}
        elif isinstance(camera, dict):
            cam = camera
        else:
            raise ValueError(f"camera must be 'orthographic', 'perspective' or a dict, got {camera!r}")
        lights = [_light_dict(light if light is not None else default_light(maps))]
        _write_scene_xml(staging / SCENE_FILE, shapes,
                         _bsdf_xml("wood", files, maps.ior, coat_roughness, coat_weight, texture_filter),
                         _camera_xml(cam, spp, resolution), _lights_xml(lights, environment), max_depth)
    return Path(scene_dir) / SCENE_FILE


def _translation(offset):
    matrix = np.eye(4)
    matrix[:3, 3] = offset
    return matrix


def _light_dict(light):
    if isinstance(light, formats.Light):
        if light.is_point:
            return {"type": "point", "position": list(light.position_m), "intensity": list(light.intensity)}
        irradiance = light.irradiance if light.irradiance is not None else np.ones(3)
        return {"type": "directional", "direction": list(light.direction), "irradiance": list(irradiance)}
    return dict(light)


PLACEMENT_KEYS = ("metres_per_uv", "scale", "rotation_deg", "box", "derepeat")


def place_mesh(mesh, scan_size_m, metres_per_uv=None, scale=1.0, rotation_deg=0.0, box=False, derepeat=False):
    """``mesh`` (an :func:`export_meshes` dict, Blender's UVs) with the texture coordinates the
    material's placement gives it (shaders.texturing, "Woodscan Mapping"), in Blender's convention:
    metres along U and V (``uv * metres_per_uv``), or with ``box`` along the axes of the
    object-space face normal (object coordinates; each triangle gets its own corners, as the
    projection switches per face); turned by ``-rotation_deg``; over the scan's size
    ``scan_size_m`` (metres) times ``scale``. Mitsuba's tangent frame follows dp/du, so the
    fiber directions turn with the scan as the node group turns them. ``metres_per_uv`` None
    and no box: the scan fills UV 0..1, the mesh is returned as it is. ``derepeat`` cannot be
    exported (a bitmap repeats): the caller warns."""
    if metres_per_uv is None and not box:
        return mesh
    mesh = dict(mesh)
    positions = np.asarray(mesh["positions"], np.float64)
    indices = np.asarray(mesh["indices"], np.int64).reshape(-1, 3)
    if box:
        corners = indices.reshape(-1)
        positions = positions[corners]
        if mesh.get("normals") is not None:
            mesh["normals"] = np.asarray(mesh["normals"], np.float64)[corners]
        tri = positions.reshape(-1, 3, 3)
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        mag = np.abs(normal)
        # The node group's switch: z where |n_z| >= |n_x|, |n_y|; else x where |n_x| >= |n_y|; else y.
        is_z = (mag[:, 2] >= mag[:, 0]) & (mag[:, 2] >= mag[:, 1])
        is_x = ~is_z & (mag[:, 0] >= mag[:, 1])
        is_y = ~is_z & ~is_x
        sign = np.where(normal > 0, 1.0, -1.0)
        t_axis = np.stack([is_z * sign[:, 2] - is_y * sign[:, 1], is_x * sign[:, 0], np.zeros(len(tri))], -1)
        b_axis = np.stack([np.zeros(len(tri)), is_z * 1.0, 1.0 - is_z], -1)
        m_u = np.einsum("tkc,tc->tk", tri, t_axis).reshape(-1)
        m_v = np.einsum("tkc,tc->tk", tri, b_axis).reshape(-1)
        indices = np.arange(len(corners)).reshape(-1, 3)
    else:
        if mesh.get("uvs") is None:
            raise formats.InputError(f"mesh {mesh.get('name')!r} has no UVs to place the scan by")
        uvs = np.asarray(mesh["uvs"], np.float64).reshape(-1, 2)
        m_u, m_v = uvs[:, 0] * float(metres_per_uv), uvs[:, 1] * float(metres_per_uv)
    theta = np.radians(float(rotation_deg))
    c, s = np.cos(theta), np.sin(theta)
    width, height = (max(float(size) * float(scale), 1e-9) for size in scan_size_m)
    mesh.update(positions=positions, indices=indices,
                uvs=np.stack([(c * m_u + s * m_v) / width, (c * m_v - s * m_u) / height], -1))
    return mesh


def export_meshes(scene_dir, meshes, camera, lights, maps_dir, spp=64, resolution=(640, 480),
                  environment=0.02, coat_roughness=model.DEFAULT_COAT_ROUGHNESS,
                  coat_weight=model.DEFAULT_COAT_WEIGHT, texture_filter="bilinear", max_depth=6,
                  flip_v=True, force=False):
    """Write a scene of arbitrary meshes wearing the maps of ``maps_dir``; return the scene path.

    meshes: list of dicts {"name": str, "positions": (n, 3), "indices": (m, 3),
    "uvs": (n, 2) (needed for the maps; Blender's convention, v up, unless flip_v is False),
    "normals": (n, 3) optional, "matrix": (4, 4) object-to-world, optional, "placement": the
    material's placement, optional (:data:`PLACEMENT_KEYS`, :func:`place_mesh`: the scan at its
    real size, repeated; without it the scan fills UV 0..1)}. The tangent
    frame is Mitsuba's: x along dp/du (+U), z the shading normal (docs/spec.md section 1).
    camera: {"type": "perspective", "matrix": camera-to-world (Blender: looks along -Z,
    +Y up), "fov_deg": horizontal/larger-axis field of view} or {"type": "orthographic",
    "matrix", "half_size": [sx, sy]}. lights: list of point/directional dicts as in
    :func:`export_scene`. Each mesh is written as ``meshes/<name>.ply``.
    """
    if not meshes:
        raise ValueError("export_meshes: no meshes given")
    with formats.atomic_folder(scene_dir, [maps_dir], force) as staging:
        maps, files = _copy_maps(maps_dir, staging)
        scan_size_m = (maps.width * maps.pixel_pitch_m, maps.height * maps.pixel_pitch_m)
        (staging / "meshes").mkdir()
        shapes = []
        used = set()
        repeat = False
        for index, mesh in enumerate(meshes):
            placement = mesh.get("placement")
            if placement:
                mesh = place_mesh(mesh, scan_size_m, **{k: placement[k] for k in PLACEMENT_KEYS if k in placement})
                repeat = repeat or placement.get("metres_per_uv") is not None or bool(placement.get("box"))
            name = _safe_name(mesh.get("name") or f"mesh_{index:03d}", used)
            uvs = mesh.get("uvs")
            if uvs is not None and flip_v:
                uvs = np.asarray(uvs, dtype=np.float64) * [1.0, -1.0] + [0.0, 1.0]
            write_ply(staging / "meshes" / f"{name}.ply", mesh["positions"], mesh["indices"], uvs,
                      mesh.get("normals"))
            matrix = np.asarray(mesh.get("matrix", np.eye(4)), dtype=np.float64).reshape(4, 4)
            shapes.append(f'<shape type="ply" id="{name}"><string name="filename" value="meshes/{name}.ply"/>'
                          f'<transform name="to_world">{_xml_matrix(matrix)}</transform>'
                          f'<boolean name="face_normals" value="{"false" if mesh.get("normals") is not None else "true"}"/>'
                          '<ref id="wood"/></shape>')
        _write_scene_xml(staging / SCENE_FILE, "\n    ".join(shapes),
                         _bsdf_xml("wood", files, maps.ior, coat_roughness, coat_weight, texture_filter,
                                   "repeat" if repeat else "clamp"),
                         _camera_xml(camera, spp, resolution),
                         _lights_xml([_light_dict(light) for light in lights], environment), max_depth)
    return Path(scene_dir) / SCENE_FILE


def _safe_name(name, used):
    clean = "".join(c if c.isalnum() or c in "_-" else "_" for c in str(name)) or "mesh"
    candidate, count = clean, 1
    while candidate in used:
        count += 1
        candidate = f"{clean}_{count}"
    used.add(candidate)
    return candidate


def load_scene(scene_dir, variant=None):
    """mi.load_file of ``scene_dir/scene.xml`` (a folder or the xml itself) after register()."""
    mi = use_variant(variant) if variant or _current_variant() is None else _mitsuba()
    register()
    path = Path(scene_dir)
    if path.is_dir():
        path = path / SCENE_FILE
    if not path.is_file():
        raise formats.FormatError(f"{path}: file not found")
    try:
        scene = mi.load_file(str(path))
    except RuntimeError as exc:
        message = " ".join(str(exc).split())
        raise formats.FormatError(f"{path}: Mitsuba cannot load the scene ({message[:300]})") from None
    return scene


def render_array(scene_dir, spp=None, variant=None, seed=0):
    """Render a scene folder; return the linear RGB image (height, width, 3) float32."""
    mi = use_variant(variant) if variant or _current_variant() is None else _mitsuba()
    scene = load_scene(scene_dir, variant=mi.variant())
    image = mi.render(scene, spp=spp or 0, seed=seed)
    return np.asarray(image, dtype=np.float32)[..., :3]


def render_scene(scene_dir, png_path, spp=None, variant=None, exr_path=None, exposure=None):
    """Render ``scene_dir/scene.xml`` to an sRGB PNG (exposure: automatic unless given;
    optionally also the linear EXR)."""
    image = render_array(scene_dir, spp, variant)
    with formats.atomic_file(png_path, inputs=[scene_dir]) as staging:
        formats.write_image(staging, preview.linear_to_srgb8(image, exposure or preview.auto_exposure(image)))
    if exr_path is not None:
        with formats.atomic_file(exr_path, inputs=[scene_dir]) as staging:
            formats.write_image(staging, image, dtype="float")
    return image
