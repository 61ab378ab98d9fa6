"""Blender materials for fitted wood maps (docs/spec.md section 4): the Blender side of ``shaders``.

Three variants, all reading the four maps of a maps folder:

- ``"osl"``: ``osl/woodscan_wood.osl``, the artist BSDF built from Cycles closures
  (Cycles with Open Shading Language on the CPU);
- ``"node_group"``: the same design from stock nodes, the group
  "Woodscan Wood BSDF" (Cycles and EEVEE; :mod:`shaders.node_group`);
- ``"probe"``: ``osl/woodscan_probe.osl``, an emission shader that shows the exact
  docs/spec.md section 2 radiance for one point light, set per frame with
  :func:`set_probe_light` (capture simulation; it ignores scene lights).

OSL script nodes are INTERNAL: the shader source lives in a text datablock
saved inside the .blend, so a saved file renders without this repository.
Both artist variants read the maps through Image Texture nodes (``shaders.texturing``): image
datablocks that follow ``relative_paths`` / ``pack``; only the probe's texture paths are OSL
strings (absolute).

Design and measured fidelity: docs/shaders.md.
"""
from __future__ import annotations

import contextlib
import warnings
from pathlib import Path

import bpy

from . import OSL_SHADERS, osl_source_path
from . import texturing
from .node_builder import NodeBuilder
from .node_group import COAT_ROUGHNESS, NODE_GROUP_NAME, build_node_group  # noqa: F401 - NODE_GROUP_NAME: part of this module's API

try:  # inside the built extension, fitter is a sibling subpackage of shaders
    from fitter import formats
except (ImportError, ValueError):  # the repository: fitter and shaders are top-level packages
    from fitter import formats

FormatError = formats.FormatError
MAP_NAMES = formats.MAP_NAMES

VARIANTS = ("osl", "node_group", "probe")
# Probe script-node input that receives each map's file path.
OSL_MAP_INPUTS = {"diffuse": "DiffuseMap", "fiber_color": "FiberColorMap",
                  "fiber_direction": "FiberDirectionMap", "highlight_width": "HighlightWidthMap"}


class MissingMapError(formats.MissingFileError):
    """A maps folder lacks maps.json or one of the four map files."""


# --------------------------------------------------------------------------- files

def map_files(maps_dir, validate=False):
    """{map name: absolute Path} of the four maps of a maps folder, and the parsed maps.json.

    validate: also read every map with the fitter's reader (:func:`fitter.formats.validate_maps`:
    readable, the right size and channels, finite, in range), not only check that the files exist.
    Raises MissingMapError naming the missing file, FormatError naming the bad file.
    """
    folder = Path(bpy.path.abspath(str(maps_dir))).resolve()
    try:
        _, doc, files = (formats.validate_maps if validate else formats.map_paths)(folder)
    except formats.MissingFileError as exc:
        raise MissingMapError(str(exc)) from None
    return files, doc


# --------------------------------------------------------------------------- scene settings

def enable_osl(scene=None):
    """Cycles on the CPU with OSL: what the osl and probe variants need to render."""
    scene = scene or bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.shading_system = True


@contextlib.contextmanager
def _cycles_engine():
    """Script nodes compile and get their sockets only while the scene's engine is Cycles."""
    scene = bpy.context.scene
    previous = scene.render.engine
    scene.render.engine = "CYCLES"
    try:
        yield
    finally:
        scene.render.engine = previous


def _osl_text(stem):
    """The text datablock holding a shipped shader's source (created or refreshed)."""
    source = osl_source_path(stem).read_text()
    name = f"{stem}.osl"
    text = bpy.data.texts.get(name)
    if text is None:
        text = bpy.data.texts.new(name)
    if text.as_string() != source:
        text.from_string(source)
    return text


def _script_node(tree, stem):
    node = tree.nodes.new("ShaderNodeScript")
    node.mode = "INTERNAL"
    with _cycles_engine():
        node.script = _osl_text(stem)
    if not node.outputs:
        raise RuntimeError(f"{stem}.osl did not compile in Cycles (no sockets on its script node); "
                           "see the console for the OSL compiler's message")
    return node


# --------------------------------------------------------------------------- materials

_ROLLBACK_KINDS = ("materials", "images", "node_groups", "texts")


@contextlib.contextmanager
def _removed_on_error():
    """On an exception inside, remove the datablocks made inside and put back the scene's
    render settings that :func:`enable_osl` changes: a failed material leaves nothing behind."""
    before = {kind: {block.as_pointer() for block in getattr(bpy.data, kind)} for kind in _ROLLBACK_KINDS}
    scene = bpy.context.scene
    engine = scene.render.engine
    cycles = getattr(scene, "cycles", None)
    cycles_settings = (cycles.device, cycles.shading_system) if cycles is not None else None
    try:
        yield
    except BaseException:
        for kind in _ROLLBACK_KINDS:  # materials first: they use the images and groups
            blocks = getattr(bpy.data, kind)
            for block in [b for b in blocks if b.as_pointer() not in before[kind]]:
                blocks.remove(block)
        scene.render.engine = engine
        if cycles_settings is not None:
            cycles.device, cycles.shading_system = cycles_settings
        raise


def _load_image(path, relative_paths, pack):
    image = bpy.data.images.load(str(path), check_existing=True)
    image.colorspace_settings.is_data = True  # maps are data, never colour-managed
    if relative_paths and bpy.data.filepath:
        with contextlib.suppress(ValueError):  # other drive on Windows
            image.filepath = bpy.path.relpath(str(path))
    if pack and not image.packed_file:
        image.pack()
    return image


def _uv_and_tangent(tree, script):
    uv = tree.nodes.new("ShaderNodeUVMap")
    uv.location = (script.location.x - 400, script.location.y - 300)
    tangent = tree.nodes.new("ShaderNodeTangent")
    tangent.direction_type = "UV_MAP"
    tangent.location = (script.location.x - 400, script.location.y - 450)
    tree.links.new(uv.outputs["UV"], script.inputs["UV"])
    tree.links.new(tangent.outputs["Tangent"], script.inputs["Tangent"])


def make_material(maps_dir, variant="osl", name=None, ior=None, coat_roughness=COAT_ROUGHNESS, coat_weight=1.0,
                  fiber_gain=1.0, diffuse_gain=1.0, relative_paths=True, pack=False, metres_per_uv=None,
                  scale=1.0, rotation_deg=0.0, box=False, derepeat=False, normal_map=True):
    """A material showing the maps folder ``maps_dir`` (docs/spec.md section 4).

    variant: "osl" (Cycles OSL artist BSDF), "node_group" (stock nodes, Cycles
    and EEVEE) or "probe" (exact one-light emission, see set_probe_light).
    ior: None takes maps.json's "ior". The osl and probe variants switch the
    current scene to Cycles on the CPU with OSL (:func:`enable_osl`).
    coat_roughness: Principled's convention (GGX alpha = coat_roughness^2).

    Placement (osl and node_group; docs/shaders.md "Placing the scan"): metres_per_uv None: the scan
    fills UV 0..1 (the capture rig's plane); a number: the scan at its real size (maps.json's
    pixel_pitch_m), the mesh's UVs spanning that many metres per unit, tiled (REPEAT). scale: the
    scan's size over its real size; rotation_deg: the grain's rotation on the surface; box: box
    (triplanar) projection in object coordinates (metres) instead of the UV map, at real size, tiled; derepeat: random-offset
    patches, blended, instead of a plain repeat. normal_map: a ``normal.exr`` in the maps folder (or
    maps.json's "normal") becomes the shading normal (the probe and the NumPy model ignore it).

    The maps are read through first with the fitter's reader
    (:func:`fitter.formats.validate_maps`), before any datablock is made:
    MissingMapError names a missing file, FormatError a bad one (not an
    image, truncated, wrong size or channels, NaN or Inf, out of range).
    Should anything fail later, what was made is removed again.
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    files, doc = map_files(maps_dir, validate=True)
    if ior is None:
        ior = float(doc.get("ior", 1.55))
    placement = {"normal_map": normal_map, "metres_per_uv": metres_per_uv, "scale": scale, "rotation_deg": rotation_deg, "box": box,
                 "derepeat": derepeat}
    with _removed_on_error():
        return _build_material(files, doc, variant, name, ior, coat_roughness, coat_weight, fiber_gain,
                               diffuse_gain, relative_paths, pack, placement)


def _build_material(files, doc, variant, name, ior, coat_roughness, coat_weight, fiber_gain, diffuse_gain,
                    relative_paths, pack, placement):
    placement = dict(placement)
    use_normal_map = placement.pop("normal_map")
    material = bpy.data.materials.new(name or f"Woodscan {Path(files['diffuse']).parent.name}")
    if material.node_tree is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            material.use_nodes = True
    tree = material.node_tree
    tree.nodes.clear()
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    output.location = (400, 0)
    material["woodscan_maps_dir"] = str(files["diffuse"].parent)
    material["woodscan_variant"] = variant
    material["woodscan_derepeat"] = bool(placement.get("derepeat"))

    if variant == "probe":
        enable_osl()
        script = _script_node(tree, OSL_SHADERS["probe"])
        script.location = (100, 0)
        for map_name, socket in OSL_MAP_INPUTS.items():
            script.inputs[socket].default_value = str(files[map_name])
        script.inputs["Ior"].default_value = ior
        script.inputs["CoatRoughness"].default_value = coat_roughness ** 2  # the model's GGX alpha
        script.inputs["CoatWeight"].default_value = coat_weight
        _uv_and_tangent(tree, script)
        tree.links.new(script.outputs[0], output.inputs["Surface"])
        return material

    images = {map_name: _load_image(files[map_name], relative_paths, pack) for map_name in OSL_MAP_INPUTS}
    normal_file = texturing.normal_map_file(files, doc) if use_normal_map else None
    if normal_file is not None:
        images["normal"] = _load_image(normal_file, relative_paths, pack)
    pitch = float(doc.get("pixel_pitch_m", 1e-5))
    mapping, blend = texturing.build_lookups(tree, images, texturing.map_means(files, doc, normal_file),
                                             (doc["width"] * pitch, doc["height"] * pitch), **placement)
    # With de-repetition the fiber term is a mixture of fiber lobes, lookup k's with weight w_k, as a
    # pixel over two fiber directions reflects. (The principal axis of two opposite fiber dips is a
    # flat axis whose highlight neither patch has: a bright network along the patch borders.) The OSL:
    # one BSDF per lookup, each with its own fiber direction and the blended rest, mixed by the
    # weights; diffuse and coat are alike in the three, so their mixture is the one BSDF's; with
    # weights (1, 0, 0) Cycles skips the other two (a Mix Shader at 0 or 1 evaluates one side). The
    # node group, whose fiber band nearly fills Cycles' SVM stack (docs/shaders.md), stays one BSDF:
    # it takes lookup k's fiber direction with probability w_k per shading sample, and the samples
    # average to the same mixture.
    taps = texturing.TAPS if placement["derepeat"] and variant == "osl" else texturing.TAPS[:1]
    shaders = []
    for index, tap in enumerate(taps):
        if variant == "osl":
            enable_osl()
            shader = _script_node(tree, OSL_SHADERS["wood"])
            inputs = {"Diffuse": "Diffuse", "Fiber Color": "FiberColor", "Fiber Direction": "FiberDirection",
                      "Highlight Width": "HighlightWidth", "Normal": "Normal"}
            values = {"Ior": ior, "CoatRoughness": coat_roughness, "CoatWeight": coat_weight,
                      "FiberGain": fiber_gain, "DiffuseGain": diffuse_gain}
        else:
            shader = tree.nodes.new("ShaderNodeGroup")
            shader.node_tree = build_node_group()
            inputs = {name: name for name in ("Diffuse", "Fiber Color", "Fiber Direction", "Highlight Width",
                                              "Normal")}
            values = {"IOR": ior, "Coat Roughness": coat_roughness, "Coat Weight": coat_weight,
                      "Fiber Gain": fiber_gain, "Diffuse Gain": diffuse_gain}
        shader.location = (100, -500 * index)
        shader.label = f"Woodscan Wood {tap}" if len(taps) > 1 else ""
        for blend_socket, shader_socket in inputs.items():
            tree.links.new(blend.outputs[blend_socket], shader.inputs[shader_socket])
        if len(taps) > 1:
            tree.links.new(_lookup_texture(tree, "fiber_direction", tap).outputs["Color"],
                           shader.inputs[inputs["Fiber Direction"]])
        if variant == "node_group" and placement["derepeat"]:
            tree.links.new(_random_lookup_direction(tree, mapping), shader.inputs["Fiber Direction"])
        tree.links.new(mapping.outputs["Tangent"], shader.inputs["Tangent"])
        for socket, value in values.items():
            shader.inputs[socket].default_value = value
        shaders.append(shader)
    _mix_by_weights(tree, mapping, shaders, output.inputs["Surface"], 0)
    if variant == "node_group":
        output.target = "CYCLES"
        eevee_output = tree.nodes.new("ShaderNodeOutputMaterial")
        eevee_output.target = "EEVEE"
        eevee_output.location = (400, -200)
        _mix_by_weights(tree, mapping, shaders, eevee_output.inputs["Surface"], "EEVEE BSDF")
    return material


def _random_lookup_direction(tree, mapping):
    """The fiber direction of lookup A, B or C with probability w_A, w_B, w_C: a white noise of the
    shading position (a new value for every sample, as the position is) against the weights' running
    sums."""
    b = NodeBuilder(tree)
    noise = b.node("ShaderNodeTexWhiteNoise", noise_dimensions="3D")
    tree.links.new(b.node("ShaderNodeNewGeometry").outputs["Position"], noise.inputs["Vector"])
    weight = mapping.outputs
    chosen = _lookup_texture(tree, "fiber_direction", "C").outputs["Color"]
    for tap, limit in (("B", b.math("ADD", weight["Weight A"], weight["Weight B"])), ("A", weight["Weight A"])):
        mix = b.node("ShaderNodeMix", data_type="VECTOR")
        sockets = {socket.identifier: socket for socket in list(mix.inputs) + list(mix.outputs)}
        tree.links.new(b.math("LESS_THAN", noise.outputs["Value"], limit), sockets["Factor_Float"])
        tree.links.new(chosen, sockets["A_Vector"])
        tree.links.new(_lookup_texture(tree, "fiber_direction", tap).outputs["Color"], sockets["B_Vector"])
        chosen = sockets["Result_Vector"]
    for index, node in enumerate(list(tree.nodes)[-b.count:]):
        node.location = (-350 + 150 * (index // 4), -700 - 120 * (index % 4))
    return chosen


def _lookup_texture(tree, map_name, tap):
    """The Image Texture node of ``map_name``'s lookup ``tap`` (texturing.build_lookups labels them)."""
    return next(node for node in tree.nodes if node.bl_idname == "ShaderNodeTexImage"
                and node.label == f"{map_name} {tap}")


def built_with_derepeat(material):
    """Whether ``material`` was made with de-repetition (files from before the flag: three BSDF nodes)."""
    return bool(material.get("woodscan_derepeat", len(wood_bsdf_nodes(material.node_tree)) == 3))


def wood_bsdf_nodes(tree):
    """The artist BSDF nodes of a material's tree (OSL script or "Woodscan Wood BSDF" group): one, or
    one per lookup with de-repetition."""
    return [node for node in tree.nodes
            if (node.bl_idname == "ShaderNodeScript" and "FiberDirection" in node.inputs)
            or (node.bl_idname == "ShaderNodeGroup" and node.node_tree is not None
                and node.node_tree.name == NODE_GROUP_NAME)]


def _mix_by_weights(tree, mapping, shaders, target, output):
    """``target`` <- the shaders' output ``output`` mixed by the Mapping node's lookup weights
    (normalised: A and B by w_B / (w_A + w_B), that and C by w_C); one shader: linked as it is."""
    if len(shaders) == 1:
        tree.links.new(shaders[0].outputs[output], target)
        return
    pair = tree.nodes.new("ShaderNodeMixShader")
    pair.location = (300, -250)
    total = tree.nodes.new("ShaderNodeMath")
    total.operation = "ADD"
    tree.links.new(mapping.outputs["Weight A"], total.inputs[0])
    tree.links.new(mapping.outputs["Weight B"], total.inputs[1])
    share = tree.nodes.new("ShaderNodeMath")
    share.operation = "DIVIDE"
    tree.links.new(mapping.outputs["Weight B"], share.inputs[0])
    tree.links.new(total.outputs[0], share.inputs[1])
    tree.links.new(share.outputs[0], pair.inputs["Fac"])      # A and B both 0 (C alone): Math's divide gives 0
    tree.links.new(shaders[0].outputs[output], pair.inputs[1])
    tree.links.new(shaders[1].outputs[output], pair.inputs[2])
    last = tree.nodes.new("ShaderNodeMixShader")
    last.location = (350, -100)
    tree.links.new(mapping.outputs["Weight C"], last.inputs["Fac"])
    tree.links.new(pair.outputs[0], last.inputs[1])
    tree.links.new(shaders[2].outputs[output], last.inputs[2])
    tree.links.new(last.outputs[0], target)


def set_probe_relief(material, normal_map, shadows, pixel_pitch_m):
    """Shade the probe material with ``normal_map`` (an EXR of (n + 1) / 2, the object's frame) and,
    with ``shadows``, trace a ray to its light (the mesh must be the sample's relief,
    ``capture_rig.relief_mesh``; the ray starts a hundredth of a pixel off the surface)."""
    node = _probe_node(material)
    node.inputs["NormalMap"].default_value = str(normal_map)
    node.inputs["Shadows"].default_value = 1 if shadows else 0
    node.inputs["ShadowBias"].default_value = 0.01 * float(pixel_pitch_m)


def _probe_node(material):
    for node in material.node_tree.nodes:
        if node.bl_idname == "ShaderNodeScript" and "LightPosition" in node.inputs:
            return node
    raise ValueError(f"material {material.name!r} is not a Woodscan probe material (make_material(..., variant='probe'))")


def set_probe_light(material, position_m, intensity_rgb):
    """Point the probe material's one light at ``position_m`` (world, metres) with RGB intensity."""
    node = _probe_node(material)
    node.inputs["LightPosition"].default_value = [float(v) for v in position_m]
    rgb = [float(v) for v in intensity_rgb]
    socket = node.inputs["LightIntensity"]
    socket.default_value = rgb if len(socket.default_value) == 3 else rgb + [1.0]

