"""What the simulated camera and LEDs do to each photograph (docs/capture.md, docs/wood.md).

Each effect is optional and unknown to the fitter (capture.json records it under
``simulated.photography`` only): the LEDs' beam falloff, vignetting, defocus, and the files
themselves (HDR EXR, LDR brackets, or one 8-bit sRGB JPEG per light as RTI domes write).
"""
from __future__ import annotations

import dataclasses

import numpy as np

# Fields added after capture.json first recorded ``photography``: written only when set, so a
# capture without them keeps its capture.json byte for byte.
_LATER_FIELDS = {"defocus_px": 0.0, "led_beam": 0.0, "jpeg_quality": 95}


@dataclasses.dataclass
class Photography:
    """How the simulated camera records each light (docs/spec.md section 3, docs/capture.md).

    brackets:     0 writes one EXR per light (values as rendered); N > 0 writes N
                  LDR exposures per light, ``ratio`` apart, clipped and quantised
                  to ``bits`` with the ``transfer`` curve, as ``image_format`` files
                  (png, tif, or jpg: 8-bit, at ``jpeg_quality``).
                  The shortest exposure maps the full scale (Noise.full_scale) to code 1.
    white_albedo: also photograph a flat white target of this albedo (RGB) under
                  every light (``white_reference``); its noise is the sample's
                  relative noise / sqrt(white_frames) (an average of frames).
    vignetting:   camera falloff 1 - v r^2 (r = 1 at the image corner) on every
                  photograph, unknown to the fitter (the white reference measures it).
    defocus_px:   a slight defocus: every photograph blurred by a Gaussian of this
                  standard deviation, in pixels (0: sharp).
    led_beam:     each LED (a point light) aimed at the sample centre emits
                  I cos^m(angle off its axis), m = led_beam (0: isotropic, as capture.json says).
    """
    brackets: int = 0
    ratio: float = 4.0
    bits: int = 8
    transfer: str = "srgb"
    image_format: str = "png"
    white_albedo: tuple | None = None
    white_frames: int = 8
    vignetting: float = 0.0
    defocus_px: float = 0.0
    led_beam: float = 0.0
    jpeg_quality: int = 95

    @property
    def has_effects(self):
        """True where the photographs differ from the rendered values (beyond noise)."""
        return bool(self.brackets or self.white_albedo is not None or self.vignetting or self.defocus_px
                    or self.led_beam)

    def record(self):
        """The dict capture.json records under ``simulated.photography``."""
        out = dataclasses.asdict(self)
        for name, default in _LATER_FIELDS.items():
            if out[name] == default and (name != "jpeg_quality" or self.image_format != "jpg"):
                del out[name]
        return out

    def vignette(self, width, height):
        """(H, W, 1) float32 falloff."""
        y, x = np.mgrid[0:height, 0:width].astype(np.float64)
        r2 = ((x + 0.5 - width / 2) ** 2 + (y + 0.5 - height / 2) ** 2) / ((width / 2) ** 2 + (height / 2) ** 2)
        return (1.0 - self.vignetting * r2).astype(np.float32)[..., None]

    def beam(self, light, positions):
        """(..., 1) float32: the LED's relative intensity toward each pixel position (..., 3)."""
        if not self.led_beam or not light.is_point:
            return None
        q = np.asarray(light.position_m, np.float64)
        axis = -q / np.linalg.norm(q)
        toward = positions - q
        cos = (toward @ axis) / np.linalg.norm(toward, axis=-1)
        return (np.maximum(cos, 0.0) ** self.led_beam).astype(np.float32)[..., None]

    def optics(self, image, falloff=None):
        """Vignetting (``falloff``: :meth:`vignette`) and defocus of one photograph (H, W, c)."""
        if falloff is not None:
            image = image * falloff
        if self.defocus_px:
            image = gaussian_blur(image, self.defocus_px)
        return image


def gaussian_blur(image, sigma):
    """``image`` (H, W, c) convolved with a Gaussian of std ``sigma`` pixels (truncated at 3 sigma,
    normalised, edges mirrored), separably, float32."""
    radius = max(1, int(np.ceil(3.0 * sigma)))
    taps = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    taps = (taps / taps.sum()).astype(np.float32)
    out = np.asarray(image, np.float32)
    for axis in (0, 1):
        pad = [(0, 0)] * out.ndim
        pad[axis] = (radius, radius)
        padded = np.pad(out, pad, mode="symmetric")
        acc = np.zeros_like(out)
        n = out.shape[axis]
        for k, weight in enumerate(taps):
            acc += weight * np.take(padded, np.arange(k, k + n), axis=axis)
        out = acc
    return out
