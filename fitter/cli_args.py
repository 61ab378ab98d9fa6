"""Argument checks shared by the commands of :mod:`fitter.cli`, and ``simulate``'s photography and
relief options (docs/spec.md section 5): the argparse group, their checks, and what they make."""
from __future__ import annotations

import math

from . import formats
from .sim import camera, relief


class CliError(formats.InputError):
    """An error for the user: printed as one line, exit status 1."""


def finite(name, value, low=-math.inf, high=math.inf, low_open=False, high_open=False):
    """CliError unless the option ``name``'s value is a finite number in the range."""
    bad = value is None or not math.isfinite(value) or value < low or value > high or \
        (low_open and value == low) or (high_open and value == high)
    if bad:
        lo = "(" if low_open else "["
        hi = ")" if high_open else "]"
        raise CliError(f"{name} must be a finite number in {lo}{low:g}, {high:g}{hi}, got {value}")
    return value


def add_surface_arguments(p):
    p.add_argument("--relief", action="store_true", help="shade with the height map's normals (docs/wood.md)")
    p.add_argument("--shadows", action="store_true", help="cast the height map's shadows")
    p.add_argument("--relief-scale", type=float, default=1.0,
                   help="multiply the height map by this for --relief and --shadows (default 1)")


def add_photography_arguments(p):
    group = p.add_argument_group("photography (docs/capture.md)")
    group.add_argument("--brackets", type=int, default=0, help="LDR exposures per light (0: one EXR per light)")
    group.add_argument("--bracket-ratio", type=float, default=4.0, help="exposure ratio between brackets (default 4)")
    group.add_argument("--bracket-bits", type=int, choices=(8, 16), default=8, help="LDR bit depth (default 8)")
    group.add_argument("--transfer", choices=("srgb", "linear"), default="srgb", help="LDR transfer curve")
    group.add_argument("--image-format", choices=("png", "tif", "jpg"), default="png", help="LDR file format")
    group.add_argument("--jpeg", action="store_true",
                       help="one 8-bit sRGB JPEG per light, as RTI domes write (--brackets 1 --image-format jpg)")
    group.add_argument("--jpeg-quality", type=int, default=95, help="JPEG quality, 1 to 100 (default 95)")
    group.add_argument("--white-reference", type=float, nargs=3, metavar=("R", "G", "B"), default=None,
                       help="also photograph a white target of this albedo under every light")
    group.add_argument("--vignetting", type=float, default=0.0, help="unknown camera falloff 1 - v r^2")
    group.add_argument("--defocus", type=float, default=0.0, help="defocus: Gaussian blur of this std, pixels")
    group.add_argument("--led-beam", type=float, default=0.0,
                       help="LED beam falloff cos^M off each LED's axis (aimed at the sample centre); 0: none")


def check_photography_arguments(args):
    if args.brackets < 0:
        raise CliError(f"--brackets must be 0 (one EXR per light) or more, got {args.brackets}")
    if args.brackets > 1:
        finite("--bracket-ratio", args.bracket_ratio, 1.0, 1e6, low_open=True)
        if args.bracket_ratio ** (args.brackets - 1) > 1e12:
            raise CliError(f"--bracket-ratio {args.bracket_ratio:g} over {args.brackets} brackets spans more than "
                           f"1e12 in exposure time")
    if args.white_reference is not None and not all(0 < v <= 1 for v in args.white_reference):
        raise CliError(f"--white-reference albedo must be in (0, 1] in every channel, got "
                       f"{' '.join(str(v) for v in args.white_reference)}")
    finite("--vignetting", args.vignetting, 0.0, 1.0, high_open=True)
    finite("--defocus", args.defocus, 0.0, 100.0)
    finite("--led-beam", args.led_beam, 0.0, 1000.0)
    if not 1 <= args.jpeg_quality <= 100:
        raise CliError(f"--jpeg-quality must be 1 to 100, got {args.jpeg_quality}")
    if args.image_format == "jpg" and args.bracket_bits != 8:
        raise CliError("--image-format jpg is 8-bit: use --bracket-bits 8")
    if args.image_format == "jpg" and not args.brackets and not args.jpeg:
        raise CliError("--image-format jpg needs --brackets N (or --jpeg)")
    finite("--relief-scale", args.relief_scale, 0.0, 1e4, low_open=True)
    if args.relief_scale != 1.0 and not (args.relief or args.shadows):
        raise CliError("--relief-scale needs --relief or --shadows")


def photography_from_args(args):
    """The camera.Photography of simulate's options (--jpeg: one 8-bit sRGB JPEG per light)."""
    brackets, image_format, bits, transfer = args.brackets, args.image_format, args.bracket_bits, args.transfer
    if args.jpeg:
        brackets, image_format, bits, transfer = max(brackets, 1), "jpg", 8, "srgb"
    return camera.Photography(brackets=brackets, ratio=args.bracket_ratio, bits=bits, transfer=transfer,
                              image_format=image_format,
                              white_albedo=tuple(args.white_reference) if args.white_reference else None,
                              vignetting=args.vignetting, defocus_px=args.defocus, led_beam=args.led_beam,
                              jpeg_quality=args.jpeg_quality)


def surface_from_args(args):
    """The relief.Relief of --relief, --shadows, --relief-scale; None for a flat sample."""
    if not (args.relief or args.shadows):
        return None
    return relief.Relief(normals=args.relief, shadows=args.shadows, scale=args.relief_scale)
