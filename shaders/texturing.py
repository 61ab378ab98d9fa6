"""The maps' texture lookups, shared by both artist variants (docs/shaders.md, "Placing the scan").

Two node groups and the image nodes between them, built into a material's tree by
:func:`build_lookups`:

- "Woodscan Mapping": where on the surface the scan goes. UV or box (triplanar, hard switch by
  the dominant axis of the object-space normal) projection; real size from the scan's width and
  height in metres (``pixel_pitch_m`` times pixels) and the UV convention (metres per UV unit);
  a scale; a grain rotation, which turns the tangent frame (the fiber directions' frame) with
  the lookup; and de-repetition: a triangle grid over the texture with a random offset per grid
  vertex, three lookups per map (Heitz & Neyret 2018).
- "Woodscan Tile Blend": the three lookups blended. Colours and widths with the
  variance-preserving operator of Heitz & Neyret, ``mean + sum w_k (x_k - mean) / sqrt(sum w_k^2)``
  (their histogram-preserving method runs it on Gaussianised maps; here it runs on the maps
  themselves: mean and variance kept, not the whole histogram). The fiber direction is an axis
  (u ~ -u): the principal axis of the weighted structure tensor ``sum w_k u_k u_k^T`` (signs
  aligned to the first lookup, then one power iteration), never component by component. The
  optional tangent-space normal map (``normal.exr``, OpenGL convention, RGB = (n + 1) / 2, or n
  itself as in the simulator's truth folders: told apart by a negative value) is decoded in the
  rotated tangent frame (a Normal Map node would use the mesh's UV tangent, not the rotated or
  box frame), blended, and becomes the shading normal of the BSDF.

With de-repetition off the weights are (1, 0, 0): one lookup, passed through unchanged.
The image nodes sit in the material (the images are the scan's); the OSL script node and the
node group "Woodscan Wood BSDF" both read their outputs, so both variants' maps are image
datablocks: relative, packable, seen by File > External Data.
"""
from __future__ import annotations

import math

from .node_builder import NodeBuilder, Scalar, new_socket as _socket, versioned_group

MAPPING_GROUP = "Woodscan Mapping"
BLEND_GROUP = "Woodscan Tile Blend"
VERSION = 2
# Sharpness of the blend weights (w^GAMMA, normalised): narrower seams between patches.
GAMMA = 3.0
TAPS = ("A", "B", "C")


def _vec(b, x, y, z=0.0):
    return b.combine(x.v if isinstance(x, Scalar) else x, y.v if isinstance(y, Scalar) else y,
                     z.v if isinstance(z, Scalar) else z)


def _mix_vec(b, factor, a, c):
    """a * (1 - factor) + c * factor for vectors (factor a Scalar)."""
    return b.vmath("ADD", b.scale(a, (1.0 - factor).v), b.scale(c, factor.v))


def _fract(x):
    return x.f("FRACT")


def build_mapping_group():
    """The node group "Woodscan Mapping" (built once; later calls return it)."""
    group, current = versioned_group(MAPPING_GROUP, VERSION)
    if current:
        return group
    _socket(group, "Scale", "INPUT", "NodeSocketFloat", 1.0, 1e-4, 1e4,
            "Size of the scan on the surface: 1 = its real size (pixel pitch x pixels)")
    _socket(group, "Grain Rotation", "INPUT", "NodeSocketFloat", 0.0, -360.0, 360.0,
            "Degrees, counter-clockwise: turns the scan and its fiber directions on the surface")
    _socket(group, "Metres per UV", "INPUT", "NodeSocketFloat", 1.0, 1e-6, 1e6,
            "UV convention: how many metres one UV unit spans on the mesh (1: UVs in metres)")
    _socket(group, "Scan Width", "INPUT", "NodeSocketFloat", 1.0, 1e-6, 1e6, "Metres (from maps.json)")
    _socket(group, "Scan Height", "INPUT", "NodeSocketFloat", 1.0, 1e-6, 1e6, "Metres (from maps.json)")
    _socket(group, "Box Projection", "INPUT", "NodeSocketFloat", 0.0, 0.0, 1.0,
            "1: project along the object's axes (object coordinates, metres before the object's scale) "
            "instead of the UV map")
    _socket(group, "De-repetition", "INPUT", "NodeSocketFloat", 0.0, 0.0, 1.0,
            "1: patches of the scan at random offsets, blended, so a large surface shows no period")
    _socket(group, "Patch Size", "INPUT", "NodeSocketFloat", 1.0, 0.05, 100.0,
            "De-repetition: the patches' size in scans (the triangle grid's spacing)")
    for tap in TAPS:
        _socket(group, f"Vector {tap}", "OUTPUT", "NodeSocketVector")
    for tap in TAPS:
        _socket(group, f"Weight {tap}", "OUTPUT", "NodeSocketFloat")
    _socket(group, "Tangent", "OUTPUT", "NodeSocketVector")
    _socket(group, "Normal", "OUTPUT", "NodeSocketVector")

    b = NodeBuilder(group)
    src = b.node("NodeGroupInput").outputs
    out = b.node("NodeGroupOutput").inputs
    S = lambda value: Scalar(b, value)  # noqa: E731
    geometry = b.node("ShaderNodeNewGeometry")
    normal = geometry.outputs["Normal"]
    coords = b.node("ShaderNodeTexCoord")
    box = S(src["Box Projection"]).clamp(0.0, 1.0)

    # UV projection: metres along U and V, tangent = the UV map's +U.
    uv_u, uv_v, _ = b.separate(coords.outputs["UV"])
    mpu = S(src["Metres per UV"])
    tangent_uv = b.node("ShaderNodeTangent", direction_type="UV_MAP").outputs["Tangent"]
    # Box projection: the dominant axis of the object-space normal; (T, B) right-handed with it.
    n_x, n_y, n_z = (S(c) for c in b.separate(coords.outputs["Normal"]))
    a_x, a_y, a_z = n_x.abs(), n_y.abs(), n_z.abs()
    is_z = (a_z - a_x).f("GREATER_THAN", -1e-9) * (a_z - a_y).f("GREATER_THAN", -1e-9)
    is_x = (1.0 - is_z) * (a_x - a_y).f("GREATER_THAN", -1e-9)
    is_y = 1.0 - is_z - is_x
    s_x, s_y, s_z = (c.f("GREATER_THAN", 0.0) * 2.0 - 1.0 for c in (n_x, n_y, n_z))
    t_obj = _vec(b, is_z * s_z - is_y * s_y, is_x * s_x, 0.0)
    b_obj = _vec(b, 0.0, is_z, 1.0 - is_z)
    position = coords.outputs["Object"]
    box_u, box_v = S(b.dot(position, t_obj)), S(b.dot(position, b_obj))
    to_world = b.node("ShaderNodeVectorTransform", vector_type="VECTOR", convert_from="OBJECT", convert_to="WORLD")
    b.link(t_obj, to_world.inputs[0])
    m_u = (1.0 - box) * (S(uv_u) * mpu) + box * box_u
    m_v = (1.0 - box) * (S(uv_v) * mpu) + box * box_v
    raw_t = _mix_vec(b, box, tangent_uv, to_world.outputs[0])
    t_surf = b.vmath("NORMALIZE", b.vmath("SUBTRACT", raw_t, b.scale(normal, b.dot(raw_t, normal))))

    # Grain rotation: the lookup turned by -theta, the tangent frame by +theta.
    theta = S(src["Grain Rotation"]).f("RADIANS")
    c, s = theta.cos(), theta.sin()
    r_u, r_v = c * m_u + s * m_v, c * m_v - s * m_u
    tex_u = r_u / (S(src["Scan Width"]) * src["Scale"]).max(1e-9)
    tex_v = r_v / (S(src["Scan Height"]) * src["Scale"]).max(1e-9)
    tangent = b.vmath("ADD", b.scale(t_surf, c.v), b.scale(b.vmath("CROSS_PRODUCT", normal, t_surf), s.v))
    b.link(b.vmath("NORMALIZE", tangent), out["Tangent"])
    b.link(normal, out["Normal"])

    # De-repetition: equilateral triangle grid (basis (1, 0), (1/2, sqrt(3)/2)) over the texture.
    derep = S(src["De-repetition"]).clamp(0.0, 1.0).f("ROUND")
    density = 1.0 / S(src["Patch Size"]).max(0.05)
    p_u, p_v = tex_u * density, tex_v * density
    k_u = p_u - p_v * (1.0 / math.sqrt(3.0))
    k_v = p_v * (2.0 / math.sqrt(3.0))
    base_u, base_v = k_u.f("FLOOR"), k_v.f("FLOOR")
    f_u, f_v = k_u - base_u, k_v - base_v
    z = 1.0 - f_u - f_v
    up = z.f("GREATER_THAN", 0.0)
    down = 1.0 - up
    corners = ((down, down), (down, up), (up, down))  # offsets of the three vertices from base
    weights = (z.abs(), up * f_v + down * (1.0 - f_v), up * f_u + down * (1.0 - f_u))
    sharp = [w.max(0.0).f("POWER", GAMMA) for w in weights]
    total = (sharp[0] + sharp[1] + sharp[2]).max(1e-9)
    for index, (tap, (du, dv)) in enumerate(zip(TAPS, corners)):
        vu, vv = base_u + du, base_v + dv
        h_u = _fract((vu * 127.1 + vv * 311.7).sin() * 43758.5453)
        h_v = _fract((vu * 269.5 + vv * 183.3).sin() * 43758.5453)
        b.link(_vec(b, tex_u + derep * h_u, tex_v + derep * h_v), out[f"Vector {tap}"])
        plain = 1.0 if index == 0 else 0.0
        b.link((derep * (sharp[index] / total) + (1.0 - derep) * plain).v, out[f"Weight {tap}"])
    return group


def build_blend_group():
    """The node group "Woodscan Tile Blend" (built once; later calls return it)."""
    group, current = versioned_group(BLEND_GROUP, VERSION)
    if current:
        return group
    for tap in TAPS:
        _socket(group, f"Diffuse {tap}", "INPUT", "NodeSocketColor", (0.4, 0.25, 0.12, 1.0))
        _socket(group, f"Fiber Color {tap}", "INPUT", "NodeSocketColor", (0.2, 0.14, 0.08, 1.0))
        _socket(group, f"Fiber Direction {tap}", "INPUT", "NodeSocketVector", (1.0, 0.0, 0.0))
        _socket(group, f"Highlight Width {tap}", "INPUT", "NodeSocketFloat", 0.1)
        _socket(group, f"Normal Map {tap}", "INPUT", "NodeSocketColor", (0.5, 0.5, 1.0, 1.0))
        _socket(group, f"Weight {tap}", "INPUT", "NodeSocketFloat", 1.0 if tap == "A" else 0.0)
    _socket(group, "Diffuse Mean", "INPUT", "NodeSocketColor", (0.4, 0.25, 0.12, 1.0))
    _socket(group, "Fiber Color Mean", "INPUT", "NodeSocketColor", (0.2, 0.14, 0.08, 1.0))
    _socket(group, "Highlight Width Mean", "INPUT", "NodeSocketFloat", 0.1)
    _socket(group, "Use Normal Map", "INPUT", "NodeSocketFloat", 0.0, 0.0, 1.0)
    _socket(group, "Normal Map Scale", "INPUT", "NodeSocketFloat", 2.0,
            description="n = RGB x scale - offset: 2, 1 for RGB = (n + 1) / 2; 1, 0 for n itself")
    _socket(group, "Normal Map Offset", "INPUT", "NodeSocketFloat", 1.0)
    _socket(group, "Tangent", "INPUT", "NodeSocketVector")
    _socket(group, "Normal", "INPUT", "NodeSocketVector")
    _socket(group, "Diffuse", "OUTPUT", "NodeSocketColor")
    _socket(group, "Fiber Color", "OUTPUT", "NodeSocketColor")
    _socket(group, "Fiber Direction", "OUTPUT", "NodeSocketVector")
    _socket(group, "Highlight Width", "OUTPUT", "NodeSocketFloat")
    _socket(group, "Normal", "OUTPUT", "NodeSocketVector")

    b = NodeBuilder(group)
    src = b.node("NodeGroupInput").outputs
    out = b.node("NodeGroupOutput").inputs
    S = lambda value: Scalar(b, value)  # noqa: E731
    w = [S(src[f"Weight {tap}"]) for tap in TAPS]
    norm = 1.0 / (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt().max(1e-9)

    # Variance-preserving blend of colours: mean + sum w_k (x_k - mean) / sqrt(sum w_k^2), >= 0.
    for name in ("Diffuse", "Fiber Color"):
        mean = src[f"{name} Mean"]
        acc = mean
        for k, tap in enumerate(TAPS):
            acc = b.vmath("ADD", acc, b.scale(b.vmath("SUBTRACT", src[f"{name} {tap}"], mean), (w[k] * norm).v))
        b.link(b.vmath("MAXIMUM", acc, b.combine(0.0, 0.0, 0.0)), out[name])
    mean = S(src["Highlight Width Mean"])
    width = mean
    for k, tap in enumerate(TAPS):
        width = width + w[k] * norm * (S(src[f"Highlight Width {tap}"]) - mean)
    b.link(width.max(1e-3).v, out["Highlight Width"])

    # Fiber direction: principal axis of sum w_k u_k u_k^T (start: signs aligned to A, one power step).
    axes = [b.vmath("NORMALIZE", src[f"Fiber Direction {tap}"]) for tap in TAPS]
    start = b.scale(axes[0], w[0].v)
    for k in (1, 2):
        sign = S(b.dot(axes[k], axes[0])).lt(0.0) * -2.0 + 1.0
        start = b.vmath("ADD", start, b.scale(axes[k], (w[k] * sign).v))
    power = b.scale(axes[0], (w[0] * b.dot(axes[0], start)).v)
    for k in (1, 2):
        power = b.vmath("ADD", power, b.scale(axes[k], (w[k] * b.dot(axes[k], start)).v))
    b.link(b.vmath("NORMALIZE", power), out["Fiber Direction"])

    # Normal map (OpenGL tangent space, RGB = (n + 1) / 2) in the rotated tangent frame.
    normal = src["Normal"]
    tangent = b.vmath("NORMALIZE", b.vmath("SUBTRACT", src["Tangent"],
                                           b.scale(normal, b.dot(src["Tangent"], normal))))
    bitangent = b.vmath("CROSS_PRODUCT", normal, tangent)
    local = b.combine(0.0, 0.0, 0.0)
    for k, tap in enumerate(TAPS):
        offset = src["Normal Map Offset"]
        decoded = b.vmath("SUBTRACT", b.scale(src[f"Normal Map {tap}"], src["Normal Map Scale"]),
                          b.combine(offset, offset, offset))
        local = b.vmath("ADD", local, b.scale(decoded, w[k].v))
    n_x, n_y, n_z = b.separate(local)
    bumped = b.vmath("ADD", b.vmath("ADD", b.scale(tangent, n_x), b.scale(bitangent, n_y)), b.scale(normal, n_z))
    use = S(src["Use Normal Map"]).clamp(0.0, 1.0)
    b.link(b.vmath("NORMALIZE", _mix_vec(b, use, normal, b.vmath("NORMALIZE", bumped))), out["Normal"])
    return group


# --------------------------------------------------------------------------- in a material

MAP_SOCKETS = {"diffuse": "Diffuse", "fiber_color": "Fiber Color", "fiber_direction": "Fiber Direction",
               "highlight_width": "Highlight Width", "normal": "Normal Map"}


def build_lookups(tree, images, means, scan_size_m, metres_per_uv=None, scale=1.0, rotation_deg=0.0,
                  box=False, derepeat=False, x=-900.0):
    """Mapping group -> image nodes (three per map) -> blend group in ``tree``; returns (mapping node, blend node).

    images: {map name: image datablock}, "normal" optional. means: {"diffuse": rgb, "fiber_color": rgb,
    "highlight_width": float}. Placement: :func:`set_placement`.
    """
    mapping = tree.nodes.new("ShaderNodeGroup")
    mapping.node_tree = build_mapping_group()
    mapping.label = "Woodscan Mapping (scale, grain rotation, projection)"
    mapping.location = (x, 0)
    blend = tree.nodes.new("ShaderNodeGroup")
    blend.node_tree = build_blend_group()
    blend.location = (x + 700, 0)
    row = 0
    for map_name, socket in MAP_SOCKETS.items():
        if map_name not in images:
            continue
        for tap in TAPS:
            texture = tree.nodes.new("ShaderNodeTexImage")
            texture.location = (x + 300, 400 - 260 * row)
            row += 1
            texture.image = images[map_name]
            texture.interpolation = "Linear"
            texture.label = f"{map_name} {tap}"
            texture.hide = tap != "A"
            tree.links.new(mapping.outputs[f"Vector {tap}"], texture.inputs["Vector"])
            tree.links.new(texture.outputs["Color"], blend.inputs[f"{socket} {tap}"])
    for tap in TAPS:
        tree.links.new(mapping.outputs[f"Weight {tap}"], blend.inputs[f"Weight {tap}"])
    tree.links.new(mapping.outputs["Tangent"], blend.inputs["Tangent"])
    tree.links.new(mapping.outputs["Normal"], blend.inputs["Normal"])
    blend.inputs["Use Normal Map"].default_value = 1.0 if "normal" in images else 0.0
    signed = bool(means.get("normal_signed"))
    blend.inputs["Normal Map Scale"].default_value = 1.0 if signed else 2.0
    blend.inputs["Normal Map Offset"].default_value = 0.0 if signed else 1.0
    blend.inputs["Diffuse Mean"].default_value = [*map(float, means["diffuse"]), 1.0]
    blend.inputs["Fiber Color Mean"].default_value = [*map(float, means["fiber_color"]), 1.0]
    blend.inputs["Highlight Width Mean"].default_value = float(means["highlight_width"])
    set_placement(tree, mapping, scan_size_m, metres_per_uv, scale, rotation_deg, box, derepeat)
    return mapping, blend


def mapping_node(tree):
    """The "Woodscan Mapping" group node of a material's tree, or None."""
    return next((node for node in tree.nodes if node.bl_idname == "ShaderNodeGroup" and node.node_tree is not None
                 and node.node_tree.name == MAPPING_GROUP), None)


def set_placement(tree, mapping, scan_size_m, metres_per_uv=None, scale=1.0, rotation_deg=0.0, box=False,
                  derepeat=False):
    """Place the scan: the inputs of the Mapping node ``mapping`` and the extension of the image nodes it
    feeds in ``tree`` (what a second Apply changes in place). metres_per_uv None (and no box): the scan
    fills UV 0..1 (the capture rig's plane), images EXTEND; a number, or box (object coordinates are
    metres): the scan at its real size ``scan_size_m`` (metres), images REPEAT."""
    physical = metres_per_uv is not None or box
    inputs = mapping.inputs
    inputs["Metres per UV"].default_value = float(metres_per_uv) if metres_per_uv is not None else 1.0
    inputs["Scan Width"].default_value = float(scan_size_m[0]) if physical else 1.0
    inputs["Scan Height"].default_value = float(scan_size_m[1]) if physical else 1.0
    inputs["Scale"].default_value = float(scale)
    inputs["Grain Rotation"].default_value = float(rotation_deg)
    inputs["Box Projection"].default_value = 1.0 if box else 0.0
    inputs["De-repetition"].default_value = 1.0 if derepeat else 0.0
    for link in tree.links:
        if link.from_node == mapping and link.to_node.bl_idname == "ShaderNodeTexImage":
            link.to_node.extension = "REPEAT" if physical else "EXTEND"


def placement_of(tree):
    """The placement :func:`set_placement` gave a material's tree, as its keyword arguments
    (metres_per_uv, scale, rotation_deg, box, derepeat; metres_per_uv None: the scan fills UV
    0..1, images EXTEND), or None where the tree has no Woodscan Mapping node."""
    mapping = mapping_node(tree)
    if mapping is None:
        return None
    inputs = mapping.inputs
    box = inputs["Box Projection"].default_value > 0.5
    physical = box or any(link.from_node == mapping and link.to_node.bl_idname == "ShaderNodeTexImage"
                          and link.to_node.extension == "REPEAT" for link in tree.links)
    return {"metres_per_uv": float(inputs["Metres per UV"].default_value) if physical else None,
            "scale": float(inputs["Scale"].default_value),
            "rotation_deg": float(inputs["Grain Rotation"].default_value), "box": box,
            "derepeat": inputs["De-repetition"].default_value > 0.5}


def map_means(files, doc, normal_file=None):
    """{"diffuse": rgb, "fiber_color": rgb, "highlight_width": float}: the maps' means (the blend's
    anchor), read band by band as :func:`fitter.formats.validate_maps` does; with ``normal_file``
    also "normal_signed": whether it holds n itself (a negative x or y somewhere: the simulator's
    truth/normal.exr) rather than (n + 1) / 2."""
    import numpy as np

    from fitter.formats import images as formats_images
    width, height = int(doc["width"]), int(doc["height"])
    rows = max(1, (1 << 16) // width)
    channels = {"diffuse": (("R", "G", "B"),), "fiber_color": (("R", "G", "B"),),
                "highlight_width": (("Y",), ("R",)), "normal": (("R", "G", "B"),)}
    files = {**files, "normal": normal_file}
    means = {}
    for name, wanted in channels.items():
        if files[name] is None:
            continue
        total, lowest = 0.0, np.inf
        with formats_images.ImageReader(files[name], wanted, size=(width, height)) as reader:
            for begin in range(0, height, rows):
                band = reader.read_rows(begin, min(height, begin + rows))
                total = total + band.reshape(-1, band.shape[-1]).sum(axis=0, dtype=np.float64)
                lowest = min(lowest, float(band[..., :2].min()))
        mean = total / (width * height)
        if name == "normal":
            means["normal_signed"] = lowest < 0.0
        else:
            means[name] = [float(v) for v in mean] if name != "highlight_width" else float(mean[0])
    return means


def normal_map_file(files, doc):
    """The maps folder's optional tangent-space normal map (maps.json "normal", else normal.exr), or None."""
    folder = files["diffuse"].parent
    entry = doc.get("maps", {}).get("normal") if isinstance(doc.get("maps"), dict) else None
    path = folder / str(entry) if entry else folder / "normal.exr"
    return path if path.is_file() else None
