"""Woodscan without the user interface: the add-on's operators from the command line.

    blender -b --factory-startup --python-exit-code 1 --python addon/batch.py -- COMMAND ...
    .venv/bin/python -m addon.batch COMMAND ...          (bpy as a module, repository root)

Commands (``--help`` on each for every option and its default: the panel's,
``properties.SETTINGS``, but for ``apply --variant``, osl here):

    sample   -o MAPS_DIR [--preset --seed --size --pitch-mm]
    simulate -o CAPTURE_DIR (--maps MAPS_DIR | --preset --size ...) [--renderer cycles|numpy
             --leds --incidence | --ring-height M, --radius --camera orthographic|pinhole
             --camera-height --noise --bits --samples --save FILE.blend]
    fit      CAPTURE_DIR -o MAPS_DIR [--fast | --refine N]
    apply    MAPS_DIR -o OUT.blend [--blend IN.blend --objects A,B --variant osl|node_group --pack
             --setup-render --slot N --asset --placement uv_metres|uv_fill|box --metres-per-uv M
             --scale S --grain-rotation DEG --derepeat ...]
    export   MAPS_DIR -o SCENE_DIR [--preview | --blend IN.blend --objects A,B] [--spp N]

Exit status 0 on success, 1 when an operator fails (its one-line error on
stderr), 2 for bad arguments. Progress lines go to stderr.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def _prepare_bpy_module():
    """With bpy as a Python module, load Blender's bundled OpenImageIO + oslquery first:
    OSL script nodes only get their sockets when oslquery imports (shaders.osl_runtime)."""
    if str(REPO_ROOT) not in sys.path:
        sys.path.insert(0, str(REPO_ROOT))
    from shaders import osl_runtime
    osl_runtime.load_oslquery()  # on failure, an OSL material reports its own clear error


def _addon():
    """The add-on package of this repository (not an installed copy), imported, not registered."""
    if str(REPO_ROOT) not in sys.path:
        sys.path.insert(0, str(REPO_ROOT))
    return importlib.import_module("addon")


def _register_addon():
    """Register the add-on from this repository; return its module."""
    addon = _addon()
    import bpy
    if not hasattr(bpy.types.Scene, "woodscan"):
        addon.register()
    return addon


class _Defaults(argparse.ArgumentDefaultsHelpFormatter):
    """--help shows an option's default where it has one."""

    def _get_help_string(self, action):
        none = action.default is None or action.default is False or action.default == ""
        return action.help if none else super()._get_help_string(action)


def build_parser():
    settings = _addon().properties
    default, choices = settings.default, settings.choices
    parser = argparse.ArgumentParser(prog="woodscan-batch", description=__doc__.split("\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    formatter = _Defaults

    def sample_options(p, required_out=True):
        p.add_argument("--preset", default=default("preset"), choices=choices("preset"), help="synthetic wood")
        p.add_argument("--seed", type=int, default=default("seed"), help="seed of the synthetic wood")
        p.add_argument("--size", type=int, default=default("size"), help="width and height, pixels")
        p.add_argument("--pitch-mm", type=float, default=default("pixel_pitch_mm"), help="pixel pitch, millimetres")

    p = sub.add_parser("sample", help="write synthetic wood maps", formatter_class=formatter)
    p.add_argument("-o", "--output", required=True, help="maps folder to write")
    sample_options(p)

    p = sub.add_parser("simulate", help="simulate a capture of a sample under the LED rig", formatter_class=formatter)
    p.add_argument("-o", "--output", required=True, help="capture folder to write")
    p.add_argument("--maps", help="maps folder of the sample (default: synthesise one, see --preset)")
    sample_options(p)
    p.add_argument("--renderer", default=default("simulation"), choices=choices("simulation"), help="simulator")
    p.add_argument("--samples", type=int, default=default("samples"), help="Cycles samples per pixel")
    p.add_argument("--leds", type=int, default=default("led_count"), help="LEDs on the ring")
    ring = p.add_mutually_exclusive_group()
    ring.add_argument("--incidence", type=float, default=default("incidence_deg"), help="ring incidence, degrees")
    ring.add_argument("--ring-height", type=float, help="ring height above the sample, metres")
    p.add_argument("--radius", type=float, default=default("radius_m"), help="ring radius, metres")
    p.add_argument("--camera", default=default("camera_type"), choices=choices("camera_type"), help="camera model")
    p.add_argument("--camera-height", type=float, default=default("camera_height_m"), help="metres")
    p.add_argument("--intensity", type=float, default=default("led_intensity"), help="LED intensity, W/sr")
    p.add_argument("--noise", type=float, default=default("noise_relative"), help="relative noise, e.g. 0.02")
    p.add_argument("--bits", type=int, default=default("noise_bits"), help="quantise to this many bits (0: off)")
    p.add_argument("--save", help="also save the .blend with the rig")

    p = sub.add_parser("fit", help="fit maps to a capture folder", formatter_class=formatter)
    p.add_argument("capture", help="capture folder")
    p.add_argument("-o", "--output", required=True, help="maps folder to write")
    p.add_argument("--fast", action="store_true", help="thesis method only, no refinement")
    p.add_argument("--refine", type=int, default=default("refine_iterations"), help="refinement iterations")

    p = sub.add_parser("apply", help="put the wood material on objects and save a .blend", formatter_class=formatter)
    p.add_argument("maps", help="maps folder")
    p.add_argument("-o", "--output", required=True, help=".blend to write")
    p.add_argument("--blend", help=".blend to open first (default: an empty file with a preview plane)")
    p.add_argument("--objects", default="", help="comma-separated object names (default: all meshes)")
    p.add_argument("--variant", default="osl", choices=choices("variant"), help="shader (the panel's: node_group)")
    p.add_argument("--ior", type=float, default=default("ior"), help="finish index (0: the maps' own)")
    p.add_argument("--coat-roughness", type=float, default=default("coat_roughness"), help="clear coat roughness")
    p.add_argument("--coat-weight", type=float, default=default("coat_weight"), help="clear coat weight")
    p.add_argument("--fiber-gain", type=float, default=default("fiber_gain"), help="fiber lobe gain")
    p.add_argument("--diffuse-gain", type=float, default=default("diffuse_gain"), help="diffuse gain")
    p.add_argument("--placement", default=default("placement"), choices=choices("placement"),
                   help="uv_metres: the scan at its real size over UVs in --metres-per-uv; uv_fill: one scan over "
                        "UV 0..1; box: real size, projected along the object's axes (no UVs needed)")
    p.add_argument("--metres-per-uv", type=float, default=default("metres_per_uv"),
                   help="metres one UV unit spans on the meshes (uv_metres)")
    p.add_argument("--scale", type=float, default=default("scale"), help="scan size over its real size")
    p.add_argument("--grain-rotation", type=float, default=default("grain_rotation_deg"),
                   help="grain rotation on the surface, degrees counter-clockwise")
    p.add_argument("--derepeat", action="store_true", help="de-repetition: random-offset patches, blended")
    p.add_argument("--absolute-paths", action="store_true", help="image paths absolute, not relative")
    p.add_argument("--pack", action="store_true", help="pack the map images into the .blend")
    p.add_argument("--setup-render", action="store_true",
                   help="switch the scene to Cycles, CPU, OSL, which the osl variant needs (without it the render "
                        "settings stay as they are, and a warning says so)")
    p.add_argument("--slot", type=int, default=default("material_slot"),
                   help="material slot to fill, 1 = the first (0: each object's active slot)")
    p.add_argument("--asset", action="store_true", help="mark the material as an asset, with a rendered preview")

    p = sub.add_parser("export", help="write a Mitsuba 3 scene", formatter_class=formatter)
    p.add_argument("maps", help="maps folder")
    p.add_argument("-o", "--output", required=True, help="scene folder to write")
    p.add_argument("--preview", action="store_true", help="a flat preview plane instead of objects")
    p.add_argument("--blend", help=".blend whose objects, camera and lights are exported")
    p.add_argument("--objects", default="", help="comma-separated object names (default: all meshes)")
    p.add_argument("--spp", type=int, default=default("export_spp"), help="Mitsuba samples per pixel")
    return parser


def _call(operator, **kwargs):
    """Run an operator; True on FINISHED. bpy.ops raises on an ERROR report: print it, one line."""
    try:
        result = operator(**kwargs)
    except RuntimeError as exc:
        print(f"woodscan: {str(exc).strip()}", file=sys.stderr)
        return False
    return "FINISHED" in result


def _core():
    """fitter.formats of this repository (no bpy)."""
    if str(REPO_ROOT) not in sys.path:
        sys.path.insert(0, str(REPO_ROOT))
    from fitter import formats
    return formats


# The first bytes of a .blend: plain, or zstd-compressed (Blender's default since 5.0).
BLEND_MAGIC = b"BLENDER"
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"


def _blend_target_problem(path):
    """Why a .blend must not be written at ``path`` (it holds something that is not a .blend), or None."""
    if not path.exists() and not path.is_symlink():
        return None
    if not path.is_file():
        return f"{path}: exists and is not a file"
    try:
        with open(path, "rb") as handle:
            head = handle.read(len(BLEND_MAGIC))
    except OSError as exc:
        return f"{path}: cannot read it ({exc.strerror})"
    if head.startswith(BLEND_MAGIC) or (head.startswith(ZSTD_MAGIC) and path.suffix == ".blend"):
        return None
    return f"{path}: exists and is not a .blend file; refusing to overwrite it"


def _check_inputs(args):
    """Everything a command can check before Blender opens or writes a file: one line, or None.

    apply: the maps, read through with the fitter's reader, the --blend to open,
    and the .blend to write (-o), which must be missing or a .blend already.
    """
    formats = _core()
    blend = getattr(args, "blend", None)
    if blend and not Path(blend).is_file():
        return f"{Path(blend).resolve()}: .blend file not found"
    if args.command == "apply":
        try:
            formats.validate_maps(Path(args.maps).resolve())
        except formats.FormatError as exc:
            return str(exc)
        return _blend_target_problem(Path(args.output).resolve())
    if args.command == "simulate" and args.save:
        return _blend_target_problem(Path(args.save).resolve())
    return None


class _AtomicBlend:
    """Save the open file to a temporary sibling of ``target`` (so relative paths are those of
    ``target``'s folder) as often as needed; ``commit()`` renames it onto ``target``. Until then
    ``target`` is untouched; ``discard()`` removes the sibling and any folders made for it."""

    def __init__(self, target):
        self.target = Path(target)
        self.partial = self.target.parent / f".{self.target.name}.partial-{os.getpid()}.blend"
        self.made = None  # the folders made for it, innermost first

    def save(self):
        import bpy
        if self.made is None:
            self.made = []
            folder = self.target.parent
            while not folder.exists() and folder != folder.parent:
                self.made.append(folder)
                folder = folder.parent
            try:
                self.target.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                print(f"woodscan: {self.target.parent}: cannot create the folder ({exc.strerror})", file=sys.stderr)
                return False
        return _call(bpy.ops.wm.save_as_mainfile, filepath=str(self.partial))

    def commit(self):
        try:
            os.replace(self.partial, self.target)
        except OSError as exc:
            print(f"woodscan: {self.target}: cannot write it ({exc.strerror})", file=sys.stderr)
            return False
        return True

    def discard(self):
        for leftover in (self.partial, Path(f"{self.partial}@")):  # Blender writes FILE@, then renames
            if leftover.exists():
                leftover.unlink()
        for folder in self.made or ():  # innermost first; only while empty
            if not folder.exists():
                continue
            try:
                folder.rmdir()
            except OSError:
                break


def _save_blend(path):
    """Save the open file as ``path``, replacing it in one rename."""
    blend = _AtomicBlend(path)
    try:
        return blend.save() and blend.commit()
    finally:
        blend.discard()


def _all_meshes():
    import bpy
    return ",".join(obj.name for obj in bpy.data.objects if obj.type == "MESH")


def _preview_plane():
    """A 10 cm plane with UVs in metres (0..0.1), a camera and a light: something to put the material on."""
    import math
    import bpy
    bpy.ops.mesh.primitive_plane_add(size=0.1)
    plane = bpy.context.active_object
    plane.name = "Woodscan Preview"
    for loop in plane.data.uv_layers.active.data:
        loop.uv = (loop.uv[0] * 0.1, loop.uv[1] * 0.1)
    bpy.ops.object.camera_add(location=(0.0, -0.16, 0.16), rotation=(math.radians(45), 0.0, 0.0))
    bpy.context.scene.camera = bpy.context.active_object
    bpy.ops.object.light_add(type="POINT", location=(0.1, -0.05, 0.15))
    bpy.context.active_object.data.energy = 5.0
    return plane


def run(args):
    problem = _check_inputs(args)
    if problem:
        print(f"woodscan: {problem}", file=sys.stderr)
        return False
    import bpy
    ops = bpy.ops.woodscan
    if args.command in ("apply", "export") and args.blend:
        bpy.ops.wm.open_mainfile(filepath=str(Path(args.blend).resolve()))
    else:
        bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.preferences.filepaths.save_version = 0  # no .blend1 beside the outputs
    _register_addon()
    scene = bpy.context.scene
    out = str(Path(args.output).resolve())

    if args.command == "sample":
        return _call(ops.create_sample, preset=args.preset, seed=args.seed, size=args.size,
                     pixel_pitch_mm=args.pitch_mm, sample_dir=out)
    if args.command == "simulate":
        sample = {"maps_dir": str(Path(args.maps).resolve())} if args.maps else {
            "preset": args.preset, "seed": args.seed, "size": args.size, "pixel_pitch_mm": args.pitch_mm,
            "sample_dir": str(Path(out).parent / f"{Path(out).name}_sample")}
        if not _call(ops.create_sample, **sample):
            return False
        ring = {"ring_mode": "height", "ring_height_m": args.ring_height} if args.ring_height else \
            {"ring_mode": "incidence", "incidence_deg": args.incidence}
        # The panel settings record the ring in capture.json's "simulated" block.
        scene.woodscan.led_count = args.leds
        scene.woodscan.radius_m = args.radius
        for key, value in ring.items():
            setattr(scene.woodscan, key, value)
        if not _call(ops.build_rig, led_count=args.leds, radius_m=args.radius, camera_type=args.camera,
                     camera_height_m=args.camera_height, led_intensity=args.intensity, **ring):
            return False
        if args.save and not _save_blend(Path(args.save).resolve()):
            return False
        return _call(ops.simulate_capture, capture_dir=out, simulation=args.renderer, samples=args.samples,
                     noise_relative=args.noise, noise_bits=args.bits)
    if args.command == "fit":
        return _call(ops.fit, capture_dir=str(Path(args.capture).resolve()), maps_dir=out,
                     fast=args.fast, refine_iterations=args.refine)
    if args.command == "apply":
        if not args.blend:
            _preview_plane()
        # Saved first (beside OUT, under a temporary name) so the map images can be stored relative
        # to the .blend's folder; OUT itself is only replaced, in one rename, once all went well.
        blend = _AtomicBlend(out)
        try:
            if not (blend.save() and _call(ops.apply_material, scan_dir=str(Path(args.maps).resolve()),
                                           variant=args.variant, ior=args.ior,
                                           coat_roughness=args.coat_roughness, coat_weight=args.coat_weight,
                                           fiber_gain=args.fiber_gain, diffuse_gain=args.diffuse_gain,
                                           placement=args.placement, metres_per_uv=args.metres_per_uv,
                                           scale=args.scale, grain_rotation_deg=args.grain_rotation,
                                           derepeat=args.derepeat,
                                           relative_paths=not args.absolute_paths, pack=args.pack,
                                           setup_render=args.setup_render, material_slot=args.slot,
                                           mark_asset=args.asset,
                                           object_names=args.objects or _all_meshes())
                    and blend.save() and blend.commit()):
                return False
        finally:
            blend.discard()
        print(f"woodscan: saved {out}", file=sys.stderr)
        return True
    if args.command == "export":
        if args.preview or not args.blend:
            return _call(ops.export_mitsuba, maps_dir=str(Path(args.maps).resolve()), export_dir=out,
                         export_what="preview", export_spp=args.spp)
        return _call(ops.export_mitsuba, maps_dir=str(Path(args.maps).resolve()), export_dir=out,
                     export_what="selected", export_spp=args.spp, object_names=args.objects or _all_meshes())
    raise AssertionError(args.command)


def main(argv=None):
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    _prepare_bpy_module()
    return 0 if run(args) else 1


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    sys.exit(code)
