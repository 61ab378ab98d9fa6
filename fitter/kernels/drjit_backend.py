"""The kernels of :mod:`fitter.kernels` in Dr.Jit: each stage is one fused kernel, on the CPU (``llvm``:
SIMD code from libLLVM 19, a thread pool per process) or on an NVIDIA GPU (``cuda``).

Kernels that sum over lights run one SIMD lane per pixel and loop over the lights
(``drjit.while_loop``), so that the per-sample values (the lobe, its gradient, the basis) stay in
registers and only the per-pixel sums are written; kernels with per-sample results run one lane per
sample. The maths is that of the NumPy reference (:mod:`fitter.kernels.numpy_backend`) in float32;
sums accumulate in float32 (as NumPy's einsum does) and come back as float64. On the CPU the
NumPy inputs are mapped without a copy and results come back as NumPy views of Dr.Jit's memory; on
CUDA they are copied to and from the GPU (the CUDA path has not run on a GPU yet: see README).
"""
from __future__ import annotations

import math

import numpy as np

from .. import model
from .base import BackendUnavailable
from .numpy_backend import _sums

LIMIT = 0.999999                      # |s . u| bound of the lobe (as fitting.lobe)
INV_PI = np.float32(1.0 / np.pi)


def _f32(a):
    return np.ascontiguousarray(a, dtype=np.float32)


class DrJitBackend:
    """The Dr.Jit kernels on ``name`` = "llvm" or "cuda"; raises BackendUnavailable where it cannot run."""

    def __init__(self, name):
        self.name = name
        where = ""
        if name == "llvm":
            from ..mitsuba.variants import configure_llvm
            where = configure_llvm()
            if where is None:
                raise BackendUnavailable("llvm: no libLLVM 19 found (install LLVM 19 or set DRJIT_LIBLLVM_PATH "
                                         "to a libLLVM.so.19)")
        try:
            import drjit as dr
        except ImportError as exc:
            raise BackendUnavailable(f"{name}: drjit is not installed ({exc})") from None
        kind = dr.JitBackend.LLVM if name == "llvm" else dr.JitBackend.CUDA
        try:
            usable = bool(dr.has_backend(kind))
        except Exception:  # noqa: BLE001 - any failure of the probe means "not usable"
            usable = False
        if not usable:
            raise BackendUnavailable(f"{name}: drjit {dr.__version__} cannot start its {name.upper()} backend here"
                                     + (f" (libLLVM: {where})" if where else " (no CUDA GPU and driver found)"))
        types = dr.llvm if name == "llvm" else dr.cuda
        self.dr, self.Float, self.Float64, self.UInt32 = dr, types.Float, types.Float64, types.UInt32
        self.description = f"drjit {dr.__version__} {name}" + (f" ({where})" if where else "")

    def thread_count(self):
        """Threads of the LLVM backend's pool now (None for CUDA)."""
        return self.dr.thread_count() if self.name == "llvm" else None

    def set_threads(self, count):
        """Threads of the LLVM backend's pool (one per worker process); CUDA ignores it."""
        if self.name == "llvm" and count != self.dr.thread_count():
            self.dr.set_thread_count(count)

    # --- moving arrays -------------------------------------------------------------------------
    def _up(self, a):
        """A NumPy array as a flat Dr.Jit Float that kernels load directly. Dr.Jit specialises a
        kernel on each input's alignment (64-byte aligned or not), so inputs are given aligned
        (copied where they are not) and every call of a kernel hits the one compiled variant."""
        a = _f32(a).reshape(-1)
        if a.ctypes.data % 64:
            buffer = np.empty(a.size + 16, np.float32)
            start = (-buffer.ctypes.data % 64) // 4
            buffer[start:start + a.size] = a
            a = buffer[start:start + a.size]
        return self.Float(a)

    def _down(self, value, shape, dtype=np.float32):
        out = value.numpy().reshape(shape)
        return out if out.dtype == dtype else out.astype(dtype)

    def _plane(self, a, pixels):
        """A (P or 1, n) plane that kernels gather from (mapped, not copied, on the CPU):
        (Float, shared); shared planes are indexed by the light alone."""
        return self.Float(_f32(a).reshape(-1)), a.shape[0] == 1 and pixels > 1

    def _per_pixel(self, a, pixels):
        """(P or 1,) or (P or 1, k) per-pixel values -> list of Float of size P (columns)."""
        a = np.asarray(a)
        if a.ndim == 1:
            a = a[:, None]
        return [self._up(np.broadcast_to(a[:, k], (pixels,))) for k in range(a.shape[1])]

    def _lights_loop(self, n, pixels, accumulators, body):
        """Loop over the n lights with one lane per pixel: ``body(index_of, accumulators)`` returns
        the new accumulators; ``index_of(shared)`` the sample index of light j for a plane."""
        dr = self.dr
        base = dr.arange(self.UInt32, pixels) * n

        def cond(j, *acc):
            return j < n

        def step(j, *acc):
            index = lambda shared: j if shared else base + j  # noqa: E731
            return (j + 1,) + tuple(body(index, acc))

        out = dr.while_loop((self.UInt32(0),) + tuple(accumulators), cond, step)
        return out[1:]

    def _gather(self, plane, index):
        buffer, shared = plane
        return self.dr.gather(self.Float, buffer, index(shared))

    # --- the lobe ------------------------------------------------------------------------------
    AXIS = ("ux", "uy", "uz", "psi_o", "gauss", "norm")
    GRADIENT = ("ca", "sa", "ce", "se", "beta", "dpo_az", "dpo_el", "k_beta")

    def _axis(self, s_out, azimuth, elevation, log_beta, pixels, gradient, pixel):
        """Per-pixel terms of the lobe (the axis u, the view side psi_o, beta's factors and, with
        ``gradient``, the view side's derivatives), computed by NumPy as the reference computes them
        and read by the kernel at ``pixel`` (its per-lane pixel index) from one (P, K) table."""
        shape = (pixels,)
        ca, sa = (np.broadcast_to(f(azimuth), shape).astype(np.float32) for f in (np.cos, np.sin))
        ce, se = (np.broadcast_to(f(elevation), shape).astype(np.float32) for f in (np.cos, np.sin))
        beta = np.broadcast_to(np.exp(log_beta), shape).astype(np.float32)
        so = np.broadcast_to(np.asarray(s_out, np.float32), (pixels, 3))
        hx_o = so[:, 0] * ca + so[:, 1] * sa
        a_o = np.clip(ce * hx_o + se * so[:, 2], -np.float32(LIMIT), np.float32(LIMIT))
        columns = {"ux": ce * ca, "uy": ce * sa, "uz": se, "psi_o": np.arcsin(a_o),
                   "gauss": np.float32(-0.5) / (beta * beta), "norm": beta * np.float32(model.SQRT_2PI)}
        if gradient:
            inv_o = np.float32(1.0) / np.sqrt(np.float32(1.0) - a_o * a_o)
            columns.update(ca=ca, sa=sa, ce=ce, se=se, beta=beta, dpo_az=ce * (so[:, 1] * ca - so[:, 0] * sa) * inv_o,
                           dpo_el=(ce * so[:, 2] - se * hx_o) * inv_o, k_beta=np.float32(-1.0) / (beta * beta))
        names = list(columns)
        table = self.Float(np.ascontiguousarray(np.stack([columns[k] for k in names], -1), np.float32).reshape(-1))
        at = pixel * len(names)
        return {k: self.dr.gather(self.Float, table, at + i) for i, k in enumerate(names)}

    def _lobe_at(self, sx, sy, sz, ax, gradient=False):
        """lobe, psi_h (and with ``gradient`` d lobe / d(az, el, log beta)) of one sample per lane."""
        dr = self.dr
        a_i = dr.clip(sx * ax["ux"] + sy * ax["uy"] + sz * ax["uz"], -LIMIT, LIMIT)
        psi_i = dr.asin(a_i)
        psi_h = psi_i + ax["psi_o"]
        half_d = (ax["psi_o"] - psi_i) * 0.5
        cos_half = dr.cos(half_d)
        lobe = dr.exp(psi_h * psi_h * ax["gauss"]) / (cos_half * cos_half * ax["norm"])
        if not gradient:
            return lobe, psi_h, None
        ca, sa, ce, se = ax["ca"], ax["sa"], ax["ce"], ax["se"]
        inv_i = dr.rsqrt(1.0 - a_i * a_i)
        dpi_az = (sy * ca - sx * sa) * ce * inv_i
        dpi_el = (sz * ce - (sx * ca + sy * sa) * se) * inv_i
        k_d = dr.tan(half_d)
        k_h = psi_h * ax["k_beta"]
        k_plus, k_minus = k_h + k_d, k_h - k_d
        ratio = psi_h / ax["beta"]
        grad = ((k_plus * ax["dpo_az"] + k_minus * dpi_az) * lobe, (k_plus * ax["dpo_el"] + k_minus * dpi_el) * lobe,
                (ratio * ratio - 1.0) * lobe)
        return lobe, psi_h, grad

    def _planes(self, s_in, t_io, signal, weights, pixels):
        planes = {"sx": self._plane(s_in[..., 0], pixels), "sy": self._plane(s_in[..., 1], pixels),
                  "sz": self._plane(s_in[..., 2], pixels), "t": self._plane(t_io, pixels)}
        if signal is not None:
            for c in range(3):
                planes[c] = self._plane(signal[..., c], pixels)
        if weights is not None:
            planes["w"] = self._plane(weights, pixels)
        return planes

    def _flat(self, s_in, s_out, azimuth, elevation, log_beta):
        """One lane per sample: (per-pixel terms gathered per sample, sx, sy, sz, pixels, n, index)."""
        dr = self.dr
        pixels = max(np.size(azimuth), np.size(elevation), np.size(log_beta), s_out.shape[0], s_in.shape[0])
        n = s_in.shape[1]
        index = dr.arange(self.UInt32, pixels * n)
        ax = self._axis(s_out, azimuth, elevation, log_beta, pixels, False, index // n)
        shared = s_in.shape[0] == 1 and pixels > 1
        at = index % n if shared else index
        sx, sy, sz = (dr.gather(self.Float, self._plane(s_in[..., k], pixels)[0], at) for k in range(3))
        return ax, sx, sy, sz, pixels, n, index

    def lobe(self, s_in, s_out, azimuth, elevation, log_beta):
        ax, sx, sy, sz, pixels, n, _ = self._flat(s_in, s_out, azimuth, elevation, log_beta)
        lobe, psi_h, _ = self._lobe_at(sx, sy, sz, ax)
        self.dr.eval(lobe, psi_h)
        return self._down(lobe, (pixels, n)), self._down(psi_h, (pixels, n))

    def _fiber(self, t_io, index, n, pixels):
        shared = t_io.shape[0] == 1 and pixels > 1
        return self.dr.gather(self.Float, self._plane(t_io, pixels)[0], index % n if shared else index)

    def colour_sums(self, s_in, s_out, t_io, signal, azimuth, elevation, log_beta, weights=None):
        """The fiber basis f = T lobe in one kernel (one lane per sample), its sums by NumPy's
        dot products: on this CPU that is faster than a per-pixel loop's gathers (docs/kernels.md)."""
        ax, sx, sy, sz, pixels, n, index = self._flat(s_in, s_out, azimuth, elevation, log_beta)
        lobe, _, _ = self._lobe_at(sx, sy, sz, ax)
        fiber = lobe * self._fiber(t_io, index, n, pixels)
        self.dr.eval(fiber)
        return _sums(self._down(fiber, (pixels, n)), signal, t_io, weights)

    def width_sums(self, s_in, s_out, t_io, signal, azimuth, elevation, betas, weights=None):
        dr = self.dr
        pixels = signal.shape[0]
        ax, sx, sy, sz, pixels, n, index = self._flat(s_in, s_out, azimuth, elevation, np.zeros(pixels))
        a_i = dr.clip(sx * ax["ux"] + sy * ax["uy"] + sz * ax["uz"], -LIMIT, LIMIT)
        psi_i = dr.asin(a_i)
        psi_h = psi_i + ax["psi_o"]
        cos_half = dr.cos((ax["psi_o"] - psi_i) * 0.5)
        base = self._fiber(t_io, index, n, pixels) / (cos_half * cos_half * np.float32(model.SQRT_2PI))
        half_sq = psi_h * psi_h * -0.5
        fibers = [base * dr.exp(half_sq * np.float32(1.0 / (b * b))) * np.float32(1.0 / b) for b in betas]
        dr.eval(*fibers)
        return [_sums(self._down(f, (pixels, n)), signal, t_io, weights) for f in fibers]

    def lm_system(self, s_in, s_out, t_io, signal, azimuth, elevation, log_beta, weights=None):
        dr = self.dr
        pixels, n = signal.shape[:2]
        ax = self._axis(s_out, azimuth, elevation, log_beta, pixels, True, dr.arange(self.UInt32, pixels))
        planes = self._planes(s_in, t_io, signal, weights, pixels)
        pairs = [(i, j) for i in range(5) for j in range(i, 5)]

        def body(index, acc):
            g = lambda key: self._gather(planes[key], index)  # noqa: E731
            lobe, _, grad = self._lobe_at(g("sx"), g("sy"), g("sz"), ax, gradient=True)
            t = g("t")
            basis = [t * grad[0], t * grad[1], t * grad[2], t * INV_PI, t * lobe]
            weighted = [b * g("w") for b in basis] if "w" in planes else basis
            y = [g(0), g(1), g(2)]
            terms = [weighted[i] * basis[j] for i, j in pairs] + [weighted[i] * y[c] for i in range(5) for c in range(3)]
            return [a + v for a, v in zip(acc, terms)]

        sums = self._lights_loop(n, pixels, [dr.zeros(self.Float, pixels) for _ in range(30)], body)
        dr.eval(*sums)
        sums = [s.numpy() for s in sums]
        gram = np.empty((pixels, 5, 5))
        for k, (i, j) in enumerate(pairs):
            gram[:, i, j] = gram[:, j, i] = sums[k]
        moments = np.stack(sums[len(pairs):], -1).reshape(pixels, 5, 3).astype(np.float64)
        return gram, moments

    # --- the signal and the IRLS ---------------------------------------------------------------
    def signal_stats(self, signal, t_io, weights=None):
        dr = self.dr
        pixels, n = signal.shape[:2]
        planes = self._planes(np.zeros((1, n, 3), np.float32), t_io, signal, weights, pixels)
        every = dr.arange(self.UInt32, pixels * n)
        r, g, b = (dr.gather(self.Float, planes[c][0], every) for c in range(3))
        grey = (r + g) + b
        grey *= np.float32(1.0 / 3.0)

        def body(index, acc):
            g = lambda key: self._gather(planes[key], index)  # noqa: E731
            d = g("t") * INV_PI
            y = [g(0), g(1), g(2)]
            w = g("w") if "w" in planes else None
            dw = d * w if w is not None else d
            yw = [v * w for v in y] if w is not None else y
            terms = [yw[c] * y[c] for c in range(3)] + [dw * d] + [dw * y[c] for c in range(3)]
            return tuple(a + v for a, v in zip(acc, terms))

        sums = self._lights_loop(n, pixels, [dr.zeros(self.Float, pixels) for _ in range(7)], body)
        dr.eval(grey, *sums)
        sums = [s.numpy().astype(np.float64) for s in sums]
        return (self._down(grey, (pixels, n)), np.stack(sums[:3], -1), sums[3], np.stack(sums[4:], -1))

    def irls_sums(self, x, weight, log_y, powers=None):
        dr = self.dr
        pixels, k = x.shape
        planes = {"x": self._plane(x, pixels), "w": self._plane(weight, pixels), "l": self._plane(log_y, pixels)}

        def body(index, acc):
            g = lambda key: self._gather(planes[key], index)  # noqa: E731
            xv, w = g("x"), g("w")
            wl = w * g("l")
            x2 = xv * xv
            terms = (w, w * xv, w * x2, w * (x2 * xv), w * (x2 * x2), wl, wl * xv, wl * x2)
            return tuple(a + v for a, v in zip(acc, terms))

        sums = self._lights_loop(k, pixels, [dr.zeros(self.Float, pixels) for _ in range(8)], body)
        dr.eval(*sums)
        sums = [s.numpy().astype(np.float64) for s in sums]
        return sums[:5], sums[5:]

    # --- geometry ------------------------------------------------------------------------------
    def _fresnel(self, c, ior):
        dr = self.dr
        c = dr.clip(c, 0.0, 1.0)
        cos_t = dr.sqrt(dr.maximum((c * c - 1.0) * (1.0 / (ior * ior)) + 1.0, 0.0))
        r_s = (c - ior * cos_t) / (c + ior * cos_t)
        r_p = (ior * c - cos_t) / (ior * c + cos_t)
        return 0.5 * (r_s * r_s + r_p * r_p)

    def point_geometry(self, lights, positions, camera, ior, coat_roughness, coat_weight, normal=None,
                       intensity=None):
        dr = self.dr
        pixels, n = len(positions), len(lights)
        positions = np.asarray(positions, np.float32)
        if camera.get("type") == "pinhole":
            wo = np.asarray(camera["position_m"], np.float32) - positions
            wo /= np.linalg.norm(wo, axis=-1, keepdims=True)
        else:
            wo = np.tile(np.array([[0.0, 0.0, 1.0]], np.float32), (pixels, 1))
        frame = None
        if normal is not None:
            from .numpy_backend import tangent_frame, to_frame
            frame = tangent_frame(np.asarray(normal, np.float64))
            wo = to_frame(wo, frame)
        s_out = model.refract_in(wo, ior)
        t_o = model.transmittance(wo, ior).astype(np.float32)
        index = dr.arange(self.UInt32, pixels * n)
        pixel, light = index // n, index % n
        at_pixel = lambda columns: [dr.gather(self.Float, c, pixel) for c in columns]  # noqa: E731
        px, py, _ = at_pixel(self._per_pixel(positions, pixels))
        lx, ly, lz = (dr.gather(self.Float, c, light) for c in self._per_pixel(np.asarray(lights, np.float32), n))
        dx, dy, dz = lx - px, ly - py, lz                   # pixels lie in z = 0 (docs/spec.md section 1)
        dist2 = dx * dx + dy * dy + dz * dz
        inv = dr.rsqrt(dist2)
        wi = [dx * inv, dy * inv, dz * inv]
        if frame is not None:
            axes = [at_pixel(self._per_pixel(axis.astype(np.float32), pixels)) for axis in frame]
            wi = [wi[0] * a[0] + wi[1] * a[1] + wi[2] * a[2] for a in axes]
        scale = []
        if intensity is not None:
            falloff = wi[2] / dist2
            scale = [falloff * dr.gather(self.Float, c, light)
                     for c in self._per_pixel(np.asarray(intensity, np.float32), n)]
        wo_s = at_pixel(self._per_pixel(wo, pixels))
        t_io = (1.0 - self._fresnel(wi[2], ior)) * dr.gather(self.Float, self._up(t_o), pixel)
        sx, sy = wi[0] * (1.0 / ior), wi[1] * (1.0 / ior)
        sz = dr.sqrt(dr.maximum(1.0 - (sx * sx + sy * sy), 0.0))
        # The clear coat's GGX term (model.ggx_coat) times its weight.
        h = [a + b for a, b in zip(wi, wo_s)]
        h_inv = 1.0 / dr.maximum(dr.norm(h), 1e-12)
        h = [v * h_inv for v in h]
        a2 = coat_roughness * coat_roughness
        denom = h[2] * h[2] * (a2 - 1.0) + 1.0
        distribution = a2 / (math.pi * denom * denom)

        def smith_g1(c):
            c = dr.clip(c, 1e-8, 1.0)
            return 2.0 / (1.0 + dr.sqrt(1.0 + a2 * ((1.0 - c * c) / (c * c))))

        cos_i, cos_o = wi[2], wo_s[2]
        value = (self._fresnel(wi[0] * h[0] + wi[1] * h[1] + wi[2] * h[2], ior) * distribution * smith_g1(cos_i)
                 * smith_g1(cos_o) / dr.maximum(4.0 * cos_i * cos_o, 1e-12))
        coat = dr.select((cos_i > 0) & (cos_o > 0), value * coat_weight, 0.0)
        dr.eval(sx, sy, sz, t_io, coat, *scale)
        s_in = model.component_planes((pixels, n), np.float32)
        for k, v in enumerate((sx, sy, sz)):
            s_in[..., k] = v.numpy().reshape(pixels, n)
        radiance_scale = None
        if scale:
            radiance_scale = np.stack([v.numpy().reshape(pixels, n) for v in scale], -1)
        return (s_in, s_out.astype(np.float32), self._down(t_io, (pixels, n)), self._down(coat, (pixels, n)),
                radiance_scale)
