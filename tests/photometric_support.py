"""Small synthetic captures for issue 17 (tests/test_photometric.py): an isotropic material,
a uniform or per-pixel normal (the lights seen in each pixel's tangent frame), shadowed and
outlier samples. Written with fitter.sim.simulate.write_capture (the simulator's noise model)."""
import numpy as np

from fitter import formats, geometry, model
from fitter.sim import rig, simulate, synth

COAT = model.DEFAULT_COAT_WEIGHT


def isotropic_maps(size, seed=0, pitch=1e-5):
    """Lambertian + coat, no fibers (k_f = 0): the oak preset's diffuse colours."""
    wood = synth.synthesize(synth.NOISE_PRESETS["oak"], seed, size, size, pitch)
    return formats.WoodMaps(wood.diffuse, np.zeros_like(wood.fiber_color), wood.fiber_direction,
                            wood.highlight_width, pitch, wood.ior)


def ring_directions(incidences_deg=(60.0,), count=100, phase_deg=0.0):
    """Distant light directions (n, 3) of rings at the given incidences."""
    out = []
    for k, inc in enumerate(incidences_deg):
        az = np.radians(phase_deg + 7.0 * k) + 2 * np.pi * np.arange(count) / count
        t = np.radians(inc)
        out.append(np.stack([np.sin(t) * np.cos(az), np.sin(t) * np.sin(az), np.full_like(az, np.cos(t))], -1))
    return np.concatenate(out)


def tangent_frame(normal):
    """(t, b, n) of unit normals (..., 3): t is +x made orthogonal to n (docs/spec.md section 4,
    the normal map's tangent frame), b = n x t."""
    n = normal / np.linalg.norm(normal, axis=-1, keepdims=True)
    t = np.zeros_like(n)
    t[..., 0] = 1.0
    t = t - np.sum(t * n, -1, keepdims=True) * n
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    return t, np.cross(n, t), n


def render(maps, directions, normal=None):
    """Flat-frame BRDF values (H, W, n, 3) of ``maps`` under distant lights, camera overhead:
    f_r in each pixel's tangent frame times max(n . wi, 0) / wi_z (radiance / (E wi_z))."""
    h, w = maps.height, maps.width
    normal = np.broadcast_to(np.array([0.0, 0.0, 1.0]), (h, w, 3)) if normal is None else normal
    t, b, n = tangent_frame(np.asarray(normal, np.float64))
    local = lambda v: np.stack([np.sum(v * t, -1), np.sum(v * b, -1), np.sum(v * n, -1)], -1)  # noqa: E731
    wo = local(np.array([0.0, 0.0, 1.0]))
    out = np.empty((h, w, len(directions), 3), np.float32)
    for k, d in enumerate(directions):
        wi = local(np.asarray(d, np.float64))
        f = model.wood_brdf(wi.astype(np.float32), wo.astype(np.float32), maps.diffuse, maps.fiber_color,
                            maps.fiber_direction, maps.highlight_width, maps.ior, coat_weight=COAT)
        out[:, :, k] = f * (np.maximum(wi[..., 2], 0.0) / d[2])[..., None]
    return out


def write(folder, maps, directions, images, noise=0.02, seed=0):
    """A radiance capture (irradiance 1) of distant lights from flat-frame BRDF images (H, W, n, 3)
    as :func:`render` gives them."""
    lights = [formats.Light(file=f"light_{k:03d}.exr", direction=np.asarray(d, float), irradiance=np.ones(3))
              for k, d in enumerate(directions)]
    simulate.write_capture(folder, maps, lights, {"type": "orthographic"}, "radiance",
                           [images[:, :, k] * np.float32(d[2]) for k, d in enumerate(directions)],
                           simulate.Noise(relative=noise, seed=seed), dtype="float")
    return folder
