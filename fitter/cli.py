"""``python -m fitter``: every command (docs/spec.md section 5): simulate, fit, from-lp, render, info,
demo, report, view, mitsuba, tile."""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
import traceback
from pathlib import Path

import numpy as np

from . import cli_args, fitting, formats, model, pipeline
from .cli_args import CliError, finite as _finite
from .sim import rig, simulate, synth
from .progress import Bar, Cancelled
from .tile import add_command as add_tile_command

PROG = "python -m fitter"
WRITES_FOLDERS = ("simulate", "fit", "from-lp", "demo", "report", "mitsuba", "view", "tile")   # these take --force


EXIT_BUG = 70    # EX_SOFTWARE: an internal error (a bug in Woodscan), its traceback printed


def _vector3(name, values):
    if any(not math.isfinite(v) for v in values):
        raise CliError(f"{name} must be three finite numbers, got {' '.join(str(v) for v in values)}")
    return np.asarray(values, float)


def _size(text):
    try:
        parts = [int(p) for p in text.lower().split("x")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be N or WxH, got {text!r}") from None
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2 or min(parts) < 1:
        raise argparse.ArgumentTypeError(f"size must be N or WxH with positive numbers, got {text!r}")
    return tuple(parts)


def _ring(text):
    """COUNT:INCIDENCE_DEG[:RADIUS_M] -> Ring."""
    try:
        parts = [float(p) for p in text.split(":")]
        return rig.Ring(count=int(parts[0]), incidence_deg=parts[1], radius_m=parts[2] if len(parts) > 2 else 0.25)
    except (ValueError, IndexError) as exc:
        raise argparse.ArgumentTypeError(f"ring must be COUNT:INCIDENCE_DEG[:RADIUS_M], got {text!r} ({exc})") from None


def add_rig_arguments(parser):
    group = parser.add_argument_group("rig")
    group.add_argument("--leds", type=int, default=100, help="LEDs on the ring (default 100)")
    group.add_argument("--incidence", type=float, default=60.0, help="ring incidence angle, degrees (default 60)")
    group.add_argument("--ring-height", type=float, default=None, help="ring height in metres (instead of --incidence)")
    group.add_argument("--radius", type=float, default=0.25, help="ring radius, metres (default 0.25)")
    group.add_argument("--distant", action="store_true", help="LEDs as distant lights (directions only)")
    group.add_argument("--ring", type=_ring, action="append", default=None, metavar="COUNT:INC[:R]",
                       help="a ring (repeat for several rings); replaces --leds/--incidence/--radius")
    group.add_argument("--gap", type=float, nargs=2, action="append", default=[], metavar=("START", "END"),
                       help="azimuth range in degrees with no LED (repeatable)")
    group.add_argument("--camera", choices=("orthographic", "pinhole"), default="orthographic")
    group.add_argument("--camera-height", type=float, default=0.5, help="pinhole height, metres (default 0.5)")
    group.add_argument("--values", choices=("brdf", "radiance"), default="brdf")
    group.add_argument("--intensity", type=float, default=1.0, help="LED intensity (W/sr)")
    group.add_argument("--intensity-spread", type=float, default=0.0, help="relative spread of LED intensities (recorded)")


def check_rig_arguments(args):
    """The rig options' ranges (add_rig_arguments): what fit would refuse in the capture is refused here."""
    if args.ring is None:
        if args.leds < 6:
            raise CliError(f"--leds must be at least 6, got {args.leds}")
        if args.ring_height is None:
            _finite("--incidence", args.incidence, 0.0, 90.0, low_open=True, high_open=True)
        else:
            _finite("--ring-height", args.ring_height, formats.MIN_HEIGHT_M, formats.POSITION_LIMIT_M)
        _finite("--radius", args.radius, 0.0, formats.POSITION_LIMIT_M, low_open=True)
    for start, end in args.gap:
        _finite("--gap START", start)
        _finite("--gap END", end)
    _finite("--camera-height", args.camera_height, formats.MIN_HEIGHT_M, formats.POSITION_LIMIT_M)
    _finite("--intensity", args.intensity, 0.0, formats.LIGHT_LIMIT, low_open=True)
    _finite("--intensity-spread", args.intensity_spread, 0.0, 10.0)


def rig_from_args(args, width, height, pitch):
    check_rig_arguments(args)
    rings = args.ring or [rig.Ring(count=args.leds, incidence_deg=None if args.ring_height is not None else args.incidence,
                                   height_m=args.ring_height, radius_m=args.radius)]
    for ring in rings:
        if args.distant:
            ring.radius_m = math.inf
            if ring.height_m is not None:
                raise CliError("--distant needs --incidence, not --ring-height")
        ring.gaps_deg = tuple(tuple(g) for g in args.gap)
    left = [len(ring.azimuths()) for ring in rings]
    if args.gap and max(left) < 6:
        raise CliError(f"--gap leaves {' and '.join(map(str, left))} LEDs on the ring{'s' if len(left) > 1 else ''}; "
                       f"fit needs a ring of at least 6")
    return rig.Rig(rings=rings, camera=args.camera, camera_height_m=args.camera_height, width=width,
                   height=height, pixel_pitch_m=pitch, intensity=args.intensity,
                   intensity_spread=args.intensity_spread, values=args.values, seed=args.seed)


def check_simulate_arguments(args):
    """simulate's options: a capture that fit would refuse is refused before anything is written."""
    _finite("--pitch", args.pitch, *formats.PIXEL_PITCH_RANGE_M)
    for name in ("noise", "read_noise", "led_error"):
        _finite(f"--{name.replace('_', '-')}", getattr(args, name), 0.0, 10.0)
    if not 0 <= args.bits <= 32:
        raise CliError(f"--bits must be 0 (off) to 32, got {args.bits}")
    cli_args.check_photography_arguments(args)
    check_rig_arguments(args)
    if not args.maps:
        width, height = args.size
        formats.check_memory(simulate.planned_memory(width, height), f"simulate --size {width}x{height}")


def cmd_simulate(args):
    width, height = args.size
    check_simulate_arguments(args)
    maps = formats.load_maps(args.maps) if args.maps else synth.synthesize(
        args.preset, args.seed, width, height, args.pitch)
    the_rig = rig_from_args(args, maps.width, maps.height, maps.pixel_pitch_m)
    noise = simulate.Noise(relative=args.noise, read=args.read_noise, bits=args.bits,
                           led_error=args.led_error, seed=args.seed)
    photography, surface = cli_args.photography_from_args(args), cli_args.surface_from_args(args)
    start = time.perf_counter()
    simulate.simulate(maps, the_rig, noise, args.output, progress=Bar("simulate", args.quiet),
                      dtype="float" if args.float else "half", photography=photography,
                      inputs=[args.maps] if args.maps else (), force=args.force, surface=surface)
    _say(args, f"wrote {args.output}: {len(the_rig.lights())} lights, {maps.width} x {maps.height}, "
               f"{time.perf_counter() - start:.1f} s")


def fit_options(args):
    """(the method's FitOptions, the RunOptions) of ``fit``'s arguments."""
    run = pipeline.RunOptions(chunk_pixels=args.chunk_pixels, threads=args.threads, processes=args.processes,
                              backend=args.backend)
    options = fitting.thesis_options() if args.fast else fitting.FitOptions(refine_iterations=args.iterations)
    return dataclasses.replace(options, estimate_gains=args.estimate_gains), run


def cmd_fit(args):
    options, run = fit_options(args)
    if args.scheduler or args.workers:
        from .pipeline import distributed
        _, report = distributed.fit_capture_distributed(args.capture, args.output, options,
                                                        scheduler=args.scheduler, workers=args.workers,
                                                        progress=Bar("fit", args.quiet), keep_maps=False,
                                                        force=args.force, run=run)
    else:
        _, report = pipeline.fit_capture(args.capture, args.output, options, progress=Bar("fit", args.quiet),
                                         keep_maps=False, force=args.force, run=run)
    _warn(args, report)
    cases = ", ".join(f"{k} {100 * v:.1f}%" for k, v in report["fit_cases"].items())
    _say(args, f"wrote {args.output}: {report['width']} x {report['height']} in {report['timings']['total_s']:.1f} s "
               f"({report['pixels_per_second']:.0f} px/s, read {report['timings']['read_s']:.1f} s); {cases}; "
               f"kernels {report['backend']['name']}")


def cmd_from_lp(args):
    from .acquire import lp
    lp.capture_from_lp(args.lp, args.output, pixel_pitch_m=args.pitch, ior=args.ior, transfer=args.transfer,
                       white_lp=args.white_lp, white_albedo=args.white_albedo, force=args.force)
    _say(args, f"wrote {args.output}")


def _light_from_args(args):
    _finite("--intensity", args.intensity, 0.0, formats.LIGHT_LIMIT, low_open=True)
    if args.light_direction is not None:
        direction = _vector3("--light-direction", args.light_direction)
        norm = np.linalg.norm(direction)
        if not norm > 0 or direction[2] < formats.MIN_DIRECTION_Z * norm:
            raise CliError("--light-direction must point above the sample (z > 0)")
        return formats.Light("render", direction=direction / norm, irradiance=np.ones(3) * args.intensity)
    if args.light_position is not None:
        position = _vector3("--light-position", args.light_position)
        if position[2] < formats.MIN_HEIGHT_M:
            raise CliError(f"--light-position must be above the sample (z >= {formats.MIN_HEIGHT_M:g} m), got z {position[2]:g}")
        if np.abs(position).max() > formats.POSITION_LIMIT_M:
            raise CliError(f"--light-position must be within {formats.POSITION_LIMIT_M:g} m of the sample")
        return formats.Light("render", position_m=position, intensity=np.ones(3) * args.intensity)
    _finite("--azimuth", args.azimuth)
    # Default: an LED of the thesis ring (60 degrees, 0.25 m), at the given azimuth.
    theta, az = math.radians(60.0), math.radians(args.azimuth)
    return formats.Light("render", position_m=np.array([0.25 * math.cos(az), 0.25 * math.sin(az), 0.25 / math.tan(theta)]),
                         intensity=np.ones(3) * args.intensity)


def cmd_render(args):
    light = _light_from_args(args)
    _finite("--camera-height", args.camera_height, formats.MIN_HEIGHT_M, formats.POSITION_LIMIT_M)
    _finite("--coat-roughness", args.coat_roughness, 0.0, 1.0, low_open=True)
    _finite("--coat-weight", args.coat_weight, 0.0, 1e3)
    _finite("--exposure", args.exposure, 0.0, 1e30)
    maps = formats.load_maps(args.maps)
    camera = {"type": "orthographic"} if args.camera == "orthographic" else {"type": "pinhole", "position_m": [0, 0, args.camera_height]}
    image = simulate.render_light(maps, light, camera, coat_roughness=args.coat_roughness, coat_weight=args.coat_weight,
                                  values="radiance")
    output = Path(args.output)
    with formats.atomic_file(output, inputs=[args.maps]) as staging:
        if output.suffix.lower() == ".exr":
            formats.write_image(staging, image, dtype="float")
        else:
            from .preview import auto_exposure, linear_to_srgb8
            formats.write_image(staging, linear_to_srgb8(image, args.exposure or auto_exposure(image)))
    _say(args, f"wrote {output}")


def describe(path):
    """A text description of a capture or maps folder."""
    path = Path(path)
    if (path / "capture.json").is_file() or path.name == "capture.json":
        cap = formats.load_capture(path)
        rings = fitting.ring_groups(cap)
        kinds = {"point" if l.is_point else "distant" for l in cap.lights}
        lines = [f"capture {cap.folder}", f"  size       {cap.width} x {cap.height}, pitch {cap.pixel_pitch_m * 1e6:.2f} um",
                 f"  values     {cap.values}, ior {cap.ior}", f"  camera     {json.dumps(cap.camera)}",
                 f"  lights     {len(cap.lights)} ({', '.join(sorted(kinds))}) in {len(rings)} ring(s)"]
        for indices, azimuths in rings:
            vec = [cap.lights[i].position_m if cap.lights[i].is_point else cap.lights[i].direction for i in indices]
            inc = np.degrees([math.atan2(math.hypot(v[0], v[1]), v[2]) for v in vec])
            lines.append(f"    ring     {len(indices)} lights at {inc.mean():.1f} deg incidence")
        files = [f for l in cap.lights for f, _ in l.sources]
        if cap.white_reference is not None:
            files += [f for sources in cap.white_reference["sources"] for f, _ in sources]
            lines.append(f"  white ref  albedo {cap.white_reference['albedo'].tolist()} (values become brdf)")
        if any(l.exposures for l in cap.lights):
            lines.append(f"  brackets   up to {max(len(l.sources) for l in cap.lights)} exposures per light, transfer {cap.transfer}")
        if cap.color is not None:
            lines.append(f"  colour     {', '.join(cap.color)} region")
        missing = [f for f in files if not (cap.folder / f).is_file()]
        lines.append(f"  images     {len(files) - len(missing)} of {len(files)} present" + (f", missing: {', '.join(missing[:5])}" if missing else ""))
        return "\n".join(lines)
    maps = formats.load_maps(path)
    u = maps.fiber_direction
    elevation = np.degrees(np.arcsin(np.clip(u[..., 2], -1, 1)))
    lines = [f"maps {path}", f"  size             {maps.width} x {maps.height}, pitch {maps.pixel_pitch_m * 1e6:.2f} um, ior {maps.ior}"]
    for name in ("diffuse", "fiber_color"):
        a = getattr(maps, name)
        lines.append(f"  {name:<16} mean {np.array2string(a.mean((0, 1)), precision=3)}  max {a.max():.3f}")
    lines.append(f"  highlight_width  median {np.median(maps.highlight_width):.3f} rad, range {maps.highlight_width.min():.3f}-{maps.highlight_width.max():.3f}")
    lines.append(f"  fiber elevation  median {np.median(elevation):.1f} deg, p95 {np.percentile(elevation, 95):.1f} deg")
    if "fit_case" in maps.extra:
        case = maps.extra["fit_case"]
        lines.append("  fit cases        " + ", ".join(f"{n} {100 * np.mean(case == c):.1f}%" for c, n in fitting.FIT_CASE_NAMES.items()))
    for key, value in maps.info.items():
        lines.append(f"  {key:<16} {json.dumps(value)}")
    return "\n".join(lines)


def cmd_info(args):
    print(describe(args.path))


def cmd_demo(args):
    """The main job on a built-in default: simulate an oak sample, fit it, write maps and previews."""
    out = Path(args.output)
    width, height = args.size
    capture_dir, maps_dir = out / "capture", out / "maps"
    for folder in (capture_dir, maps_dir):    # both checked before any work
        formats.check_output_folder(folder, force=args.force)
    formats.check_memory(simulate.planned_memory(width, height), f"demo --size {width}x{height}")
    maps = synth.synthesize("oak", args.seed, width, height)
    the_rig = rig.Rig(width=width, height=height, seed=args.seed)
    _say(args, f"demo: simulating flat-sawn oak (docs/wood.md), {width} x {height} at {maps.pixel_pitch_m * 1e6:.0f} um, "
               f"100 LEDs at 60 degrees, 2% noise -> {capture_dir}")
    simulate.simulate(maps, the_rig, simulate.Noise(relative=0.02, seed=args.seed), capture_dir,
                      progress=Bar("simulate", args.quiet), force=args.force)
    _say(args, f"demo: fitting -> {maps_dir}")
    fitted, report = pipeline.fit_capture(capture_dir, maps_dir, fitting.FitOptions(), progress=Bar("fit", args.quiet),
                                     force=args.force)
    _warn(args, report)
    angle = np.degrees(np.arccos(np.clip(np.abs(np.sum(fitted.fiber_direction * maps.fiber_direction, -1)), 0, 1)))
    has_fiber = maps.fiber_color.mean(-1) > 0
    rel = np.abs(fitted.highlight_width - maps.highlight_width) / maps.highlight_width
    _say(args, f"demo: fit {report['timings']['total_s']:.1f} s; against the truth: fiber axis median "
               f"{np.median(angle[has_fiber]):.3f} deg, highlight width median {100 * np.median(rel[has_fiber]):.2f}%")
    _say(args, f"demo: maps in {maps_dir}, previews in {maps_dir / 'preview'}, report {maps_dir / 'report.json'}")


def cmd_report(args):
    """The HTML report of one fit (MAPS_DIR). The benchmark report is research code: python -m lab.bench_report."""
    from . import report
    log = (lambda text: None) if args.quiet else (lambda text: print(text, file=sys.stderr))
    page = report.maps_report(args.maps, args.output or Path(args.maps) / "report", args.capture, log=log,
                              force=args.force)
    _say(args, f"wrote {page}")


def cmd_mitsuba(args):
    """The maps as a Mitsuba 3 scene folder (fitter/mitsuba), optionally rendered to a PNG."""
    from . import mitsuba
    if args.spp < 1:
        raise CliError(f"--spp must be at least 1, got {args.spp}")
    maps = formats.load_maps(args.maps_dir)
    light = mitsuba.default_light(maps, args.incidence, args.azimuth)
    scene = mitsuba.export_scene(args.maps_dir, args.output, spp=args.spp, light=light,
                                 environment=args.environment, camera=args.camera, force=args.force)
    _say(args, f"wrote {scene}")
    if args.render:
        mitsuba.render_scene(args.output, args.render, args.spp, args.variant)
        _say(args, f"wrote {args.render}")


def cmd_view(args):
    """A static WebGL2 page that relights the maps (fitter/viewer.py); --serve serves it on localhost."""
    from . import viewer
    page = viewer.write_page(args.maps, args.output, capture_dir=args.capture, title=args.title, force=args.force)
    _say(args, f"wrote {page}")
    if args.serve:
        def ready(url, server):
            print(f"serving {Path(args.output)} at {url} (Ctrl-C to stop)", file=sys.stderr, flush=True)
        try:
            viewer.serve(args.output, args.port, ready=ready)
        except KeyboardInterrupt:
            print("stopped", file=sys.stderr)
    return 0


def _say(args, text):
    if not getattr(args, "quiet", False):
        print(text, file=sys.stderr)


def _warn(args, report):
    """report.json's warnings, one line each on stderr (also with -q: they are about the result)."""
    for text in report.get("warnings", []):
        print(f"{PROG} {args.command}: warning: {text}", file=sys.stderr)


def build_parser():
    parser = argparse.ArgumentParser(prog=PROG, description="Woodscan: finished-wood BRDF maps from an LED-orbit capture.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="synthetic wood + LED hoop -> capture folder (with truth/)")
    p.add_argument("-o", "--output", required=True, help="capture folder to write")
    p.add_argument("--preset", choices=sorted(synth.PRESETS), default="oak")
    p.add_argument("--maps", help="simulate these maps instead of a preset")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", type=_size, default=(256, 256), help="N or WxH pixels (default 256)")
    p.add_argument("--pitch", type=float, default=1e-5, help="pixel pitch, metres (default 1e-5)")
    p.add_argument("--noise", type=float, default=0.02, help="relative (shot-like) noise std (default 0.02)")
    p.add_argument("--read-noise", type=float, default=0.0, help="read noise std, fraction of full scale")
    p.add_argument("--bits", type=int, default=0, help="quantise to this bit depth (0: off)")
    p.add_argument("--led-error", type=float, default=0.0, help="unknown relative error of each LED's intensity")
    p.add_argument("--float", action="store_true", help="write float EXRs (default half)")
    cli_args.add_surface_arguments(p)
    add_rig_arguments(p)
    cli_args.add_photography_arguments(p)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("fit", help="capture folder -> maps folder (docs/spec.md section 5)")
    p.add_argument("capture")
    p.add_argument("-o", "--output", required=True, help="maps folder to write")
    p.add_argument("--fast", action="store_true", help="the thesis method alone (no model refinement)")
    p.add_argument("--iterations", type=int, default=8, help="Levenberg-Marquardt iterations (default 8)")
    p.add_argument("--estimate-gains", action="store_true",
                   help="estimate each light's intensity from the data (dome LEDs differ, no white target)")
    p.add_argument("--chunk-pixels", type=int, default=8192, help="pixels per row band (bounds memory)")
    p.add_argument("--threads", type=int, default=0, help="threads fitting bands in one process (default: up to 2)")
    p.add_argument("--processes", type=int, default=0,
                   help="worker processes (default: one per core from a quarter megapixel; 1: one process)")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address: fit tiles on that cluster")
    p.add_argument("--workers", type=int, default=0, help="fit tiles on a local Dask cluster of N workers")
    p.add_argument("--backend", choices=("auto", "numpy", "llvm", "cuda"), default="auto",
                   help="the fit's kernels (Dr.Jit llvm/cuda or numpy); auto: llvm where libLLVM 19 loads")
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser("from-lp", help="RTI light file (.lp) and its images -> capture folder")
    p.add_argument("lp", help=".lp file: image count, then 'image x y z' per line")
    p.add_argument("-o", "--output", required=True, help="capture folder to write")
    p.add_argument("--pitch", type=float, default=1e-5, help="pixel pitch, metres (default 1e-5)")
    p.add_argument("--ior", type=float, default=1.55)
    p.add_argument("--transfer", choices=("srgb", "linear"), default="srgb", help="of 8/16-bit images")
    p.add_argument("--white-lp", default=None, help=".lp file of a white target under the same lights")
    p.add_argument("--white-albedo", type=float, nargs=3, default=None, metavar=("R", "G", "B"))
    p.set_defaults(func=cmd_from_lp)

    p = sub.add_parser("render", help="maps under one light -> EXR (radiance) or PNG (sRGB)")
    p.add_argument("maps")
    p.add_argument("-o", "--output", required=True, help=".exr or .png")
    light = p.add_mutually_exclusive_group()
    light.add_argument("--light-position", type=float, nargs=3, metavar=("X", "Y", "Z"), help="point light, metres")
    light.add_argument("--light-direction", type=float, nargs=3, metavar=("X", "Y", "Z"), help="distant light direction")
    p.add_argument("--azimuth", type=float, default=90.0, help="without a light: LED of the 60 degree ring at this azimuth")
    p.add_argument("--intensity", type=float, default=1.0)
    p.add_argument("--camera", choices=("orthographic", "pinhole"), default="orthographic")
    p.add_argument("--camera-height", type=float, default=0.5)
    p.add_argument("--coat-roughness", type=float, default=model.DEFAULT_COAT_ROUGHNESS)
    p.add_argument("--coat-weight", type=float, default=model.DEFAULT_COAT_WEIGHT)
    p.add_argument("--exposure", type=float, default=0.0, help="PNG exposure (0: auto)")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("view", help="maps -> a static WebGL2 page that relights them (docs/viewer.md)")
    p.add_argument("maps")
    p.add_argument("-o", "--output", required=True, help="page folder to write (index.html, textures/)")
    p.add_argument("--capture", help="the capture whose orbit the LED-ring mode plays (default: report.json's)")
    p.add_argument("--title", help="page title (default: the maps folder's name)")
    p.add_argument("--serve", action="store_true", help="then serve the page on localhost until Ctrl-C")
    p.add_argument("--port", type=int, default=8000, help="port for --serve (default 8000; 0: any free one)")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("info", help="describe a capture or maps folder")
    p.add_argument("path")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("demo", help="the main job: simulate an oak sample, fit it, write maps and previews")
    p.add_argument("-o", "--output", default="out/demo")
    p.add_argument("--size", type=_size, default=(256, 256))
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("report", help="HTML report of one fit (the benchmark report: python -m lab.bench_report)")
    p.add_argument("maps", help="a maps folder")
    p.add_argument("--capture", help="the fit's capture, for the worst pixels (default: report.json's)")
    p.add_argument("-o", "--output", help="folder for index.html and PNGs (default MAPS_DIR/report)")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("mitsuba", help="export a maps folder as a Mitsuba 3 scene (and render it)",
                       description="Write MAPS_DIR as a Mitsuba 3 scene: the maps on a flat sample, an overhead "
                                   "camera, a point light and a constant environment (docs/mitsuba.md).")
    p.add_argument("maps_dir", metavar="MAPS_DIR", help="maps folder (docs/spec.md section 4)")
    p.add_argument("-o", "--output", metavar="SCENE_DIR", required=True, help="scene folder to write")
    p.add_argument("--render", metavar="PNG", help="also render the scene to this PNG")
    p.add_argument("--spp", type=int, default=64, help="samples per pixel (default 64)")
    p.add_argument("--camera", choices=("orthographic", "perspective"), default="orthographic")
    p.add_argument("--incidence", type=float, default=60.0, help="light incidence, degrees (default 60)")
    p.add_argument("--azimuth", type=float, default=0.0, help="light azimuth from +x, degrees (default 0)")
    p.add_argument("--environment", type=float, default=0.02, help="constant environment radiance (0: none)")
    p.add_argument("--variant", default=None, help="Mitsuba variant (default llvm_ad_rgb, else scalar_rgb)")
    p.set_defaults(func=cmd_mitsuba)

    add_tile_command(sub, _say)     # fitter/tile.py

    for name, action in sub.choices.items():
        action.add_argument("-q", "--quiet", action="store_true", help="no progress or messages on stderr (errors and warnings still)")
        if name in WRITES_FOLDERS:
            action.add_argument("--force", action="store_true",
                                help="replace an output folder that holds files Woodscan did not write (never one "
                                     "that is or holds an input, the working directory, the home folder or /)")
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = args.func(args)
    except formats.InputError as exc:       # FormatError, CliError: our checks of the input
        return _error(args, str(exc))
    except OSError as exc:                  # a file the user named, or the disk under the output
        text = formats.user_os_error(exc, getattr(args, "output", None))
        return _error(args, text) if text is not None else _bug(args, exc)
    except MemoryError:
        return _error(args, f"out of memory, although the plan was under the cap of "
                            f"{formats.memory_cap_bytes() / (1 << 30):.3g} GiB: the machine has less free memory; "
                            f"set ${formats.MEMORY_CAP_ENV} lower, or make the job smaller")
    except Cancelled:
        print(f"{PROG} {args.command}: cancelled; nothing written", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(f"{PROG} {args.command}: interrupted; nothing written", file=sys.stderr)
        return 130
    except Exception as exc:                # anything else is ours
        return _bug(args, exc)
    return result if isinstance(result, int) else 0


def _error(args, text):
    """A user error: one line on stderr, exit status 1."""
    text = " ".join(text.split()) or "error"
    print(f"{PROG} {args.command}: error: {text}", file=sys.stderr)
    return 1


def _bug(args, exc):
    """An internal error: not the user's input but a bug in Woodscan. Traceback, then one line saying so."""
    traceback.print_exception(exc, file=sys.stderr)
    print(f"{PROG} {args.command}: internal error ({type(exc).__name__}): this is a bug in Woodscan, not a "
          f"problem with the input; please report it to the Woodscan developers (the project's issue tracker) "
          f"with the command line and the traceback above", file=sys.stderr)
    return EXIT_BUG
