"""The demo's table exported to Mitsuba 3 with the add-on's Export Mitsuba (docs/img/mitsuba_table.png).

    .venv/bin/python docs/make_mitsuba_table.py [--blend out/demo/blend/woodscan_demo.blend] [--work out/mitsuba_table]

Opens the demo .blend (``blend/make_demo.py``, which ``scripts/demo`` runs), adds a sun in the
direction of its area light (the export takes point and sun lights), and exports the table twice
with ``woodscan.export_mitsuba``: as its material places the scan (real size from the pixel pitch,
UVs in metres, repeated), and with the material set to "UV fills the scan" (one scan over UV 0..1,
what the export wrote whatever the placement before it read it). Renders both with Mitsuba (32
spp, 480 x 270) and writes them side by side, left placed, right filling.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--blend", default=str(ROOT / "out" / "demo" / "blend" / "woodscan_demo.blend"))
    parser.add_argument("--work", default=str(ROOT / "out" / "mitsuba_table"))
    parser.add_argument("--png", default=str(ROOT / "docs" / "img" / "mitsuba_table.png"))
    parser.add_argument("--spp", type=int, default=32)
    args = parser.parse_args(argv)
    blend = Path(args.blend)
    if not blend.is_file():
        sys.exit(f"make_mitsuba_table: {blend}: no demo .blend (run blend/make_demo.py first)")
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="woodscan-mitsuba-table-"))
    from addon import batch
    batch._prepare_bpy_module()
    import bpy
    import numpy as np
    batch._register_addon()
    from fitter import formats, mitsuba
    from shaders import texturing

    bpy.ops.wm.open_mainfile(filepath=str(blend))
    scene = bpy.context.scene
    scene.camera = scene.objects["Showcase Camera"]
    sun = bpy.data.objects.new("Key", bpy.data.lights.new("Key", "SUN"))
    sun.data.energy = 3.0
    sun.rotation_euler = scene.objects["Window"].rotation_euler
    scene.collection.objects.link(sun)
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 960, 540, 50
    table = scene.objects["Table"]
    material = table.active_material
    maps_dir = Path(material["woodscan_maps_dir"])
    doc = formats.load_maps(maps_dir)
    size_m = (doc.width * doc.pixel_pitch_m, doc.height * doc.pixel_pitch_m)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    mitsuba.configure_llvm()
    images = []
    for name in ("placed", "filling"):
        if name == "filling":
            texturing.set_placement(material.node_tree, texturing.mapping_node(material.node_tree), size_m)
        scene_dir = work / name
        result = bpy.ops.woodscan.export_mitsuba(maps_dir=str(maps_dir), export_dir=str(scene_dir),
                                                 export_what="selected", export_spp=args.spp,
                                                 object_names=table.name)
        if result != {"FINISHED"}:
            sys.exit(f"make_mitsuba_table: export {name}: {result}")
        images.append(mitsuba.render_array(scene_dir, args.spp))
    scale = float(np.quantile(images[0], 0.995)) or 1.0
    tiles = [np.clip(image[..., :3] / scale, 0.0, 1.0) ** (1 / 2.2) for image in images]
    gap = np.ones((tiles[0].shape[0], 4, 3))
    picture = np.concatenate([tiles[0], gap, tiles[1]], axis=1)
    Path(args.png).parent.mkdir(parents=True, exist_ok=True)
    formats.write_image(Path(args.png), np.round(picture * 255).astype(np.uint8))
    print(f"make_mitsuba_table: wrote {args.png} (left: placed as the material places it; "
          "right: one scan over UV 0..1)")


if __name__ == "__main__":
    main()
