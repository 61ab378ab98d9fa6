"""The fit's kernels (fitter.kernels): every Dr.Jit kernel equals the NumPy reference to float32
rounding, on random bands and on real ones; whole fits agree within the tolerance docs/kernels.md
states; the backend is chosen, reported and refused as docs/spec.md section 5 says."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fitter import fitting, formats, kernels, model, pipeline
from fitter.sim import rig, simulate, synth
from tests.helpers import simulate_capture

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = kernels.load("numpy")
DRJIT = ("llvm", "cuda")
# float32 rounding: max |drjit - numpy| within this share of max |numpy| (sums of 100 float32 terms,
# transcendental functions of Dr.Jit's own; measured up to 6e-7, and 4e-6 for the GGX coat).
TOLERANCE = 2e-5


def backend(name):
    ok, why = kernels.available(name)
    if not ok:
        pytest.skip(f"backend {name} cannot run here: {why}")
    return kernels.load(name)


@pytest.fixture(params=DRJIT)
def compiled(request):
    return backend(request.param)


def assert_close(name, ref, got, tolerance=TOLERANCE):
    ref, got = np.asarray(ref, np.float64), np.asarray(got, np.float64)
    assert ref.shape == got.shape, name
    scale = np.max(np.abs(ref)) + 1e-30
    error = np.max(np.abs(ref - got)) / scale
    assert error <= tolerance, f"{name}: max |difference| is {error:.2e} of max |reference|"


def random_band(pixels=1500, n=100, seed=0, shared=False):
    rng = np.random.default_rng(seed)
    rows = 1 if shared else pixels
    s_in = model.component_planes((rows, n), np.float32)
    v = rng.normal(size=(rows, n, 3))
    v[..., 2] = np.abs(v[..., 2]) + 1.0
    s_in[:] = v / np.linalg.norm(v, axis=-1, keepdims=True)
    s_out = (np.array([[0.05, -0.03, 0.998]]) + rng.normal(0, 0.02, (pixels, 3))).astype(np.float32)
    params = rng.uniform(0, np.pi, pixels), rng.uniform(-0.6, 0.6, pixels), np.log(rng.uniform(0.02, 0.5, pixels))
    signal = np.ascontiguousarray(rng.random((3, pixels, n), np.float32)).transpose(1, 2, 0)
    t_io = rng.uniform(0.8, 1.0, (rows, n)).astype(np.float32)
    weights = rng.uniform(0, 1, (pixels, n)).astype(np.float32)
    return s_in, s_out, t_io, signal, params, weights


def compare_band(kern, s_in, s_out, t_io, signal, params, weights):
    az, el, lb = params
    for w in (None, weights):
        label = "weighted " if w is not None else ""
        for k, (a, b) in enumerate(zip(REFERENCE.lobe(s_in, s_out, az, el, lb), kern.lobe(s_in, s_out, az, el, lb))):
            assert_close(f"lobe output {k}", a, b)
        ref = REFERENCE.colour_sums(s_in, s_out, t_io, signal, az, el, lb, w)
        got = kern.colour_sums(s_in, s_out, t_io, signal, az, el, lb, w)
        for name, a, b in zip(("ff", "df", "fy"), ref, got):
            assert_close(f"{label}colour_sums {name}", a, b)
        widths = (0.04, 0.12, 0.34)
        for beta, ref, got in zip(widths, REFERENCE.width_sums(s_in, s_out, t_io, signal, az, el, widths, w),
                                  kern.width_sums(s_in, s_out, t_io, signal, az, el, widths, w)):
            for name, a, b in zip(("ff", "df", "fy"), ref, got):
                assert_close(f"{label}width_sums beta {beta} {name}", a, b)
        ref = REFERENCE.lm_system(s_in, s_out, t_io, signal, az, el, lb, w)
        got = kern.lm_system(s_in, s_out, t_io, signal, az, el, lb, w)
        for name, a, b in zip(("gram", "moments"), ref, got):
            for row in range(5):        # each basis function has its own scale
                assert_close(f"{label}lm_system {name} row {row}", a[:, row], b[:, row])
        if t_io.shape[0] == signal.shape[0]:
            for name, a, b in zip(("grey", "energy", "dd", "dy"), REFERENCE.signal_stats(signal, t_io, w),
                                  kern.signal_stats(signal, t_io, w)):
                assert_close(f"{label}signal_stats {name}", a, b)


@pytest.mark.parametrize("shared", [False, True], ids=["per-pixel", "shared-lights"])
def test_kernels_equal_numpy_on_random_bands(compiled, shared):
    compare_band(compiled, *random_band(shared=shared))


def test_irls_sums_equal_numpy(compiled):
    rng = np.random.default_rng(1)
    x = rng.normal(0, 0.1, (900, 40)).astype(np.float32)
    weight = rng.random((900, 40), np.float32)
    log_y = rng.normal(size=(900, 40)).astype(np.float32)
    for part, ref, got in zip("st", REFERENCE.irls_sums(x, weight, log_y), compiled.irls_sums(x, weight, log_y)):
        for k, (a, b) in enumerate(zip(ref, got)):
            assert_close(f"irls_sums {part}[{k}]", a, b)


@pytest.mark.parametrize("camera", [{"type": "orthographic"}, {"type": "pinhole", "position_m": [0.01, 0.0, 0.4]}],
                         ids=["orthographic", "pinhole"])
@pytest.mark.parametrize("tilted", [False, True], ids=["flat", "normal"])
def test_point_geometry_equals_numpy(compiled, camera, tilted):
    rng = np.random.default_rng(2)
    lights = np.stack([[0.25 * np.cos(t), 0.25 * np.sin(t), 0.144] for t in np.linspace(0, 2 * np.pi, 100, False)])
    positions = np.zeros((700, 3))
    positions[:, :2] = rng.uniform(-0.03, 0.03, (700, 2))
    normal = np.tile([0.1, -0.05, 1.0], (700, 1)) + rng.normal(0, 0.02, (700, 3)) if tilted else None
    intensity = rng.uniform(0.5, 1.5, (100, 3))
    ref = REFERENCE.point_geometry(lights, positions, camera, 1.55, 0.05, 1.0, normal, intensity)
    got = compiled.point_geometry(lights, positions, camera, 1.55, 0.05, 1.0, normal, intensity)
    for name, a, b in zip(("s_in", "s_out", "t_io", "coat", "scale"), ref, got):
        assert_close(f"point_geometry {name}", a, b)


def test_reference_geometry_is_the_fitters_own():
    """The reference point_geometry is band_geometry + refraction + T + coat of fitter.fitting, exactly,
    and with normal +z it is the sample frame itself."""
    rng = np.random.default_rng(3)
    lights = rng.uniform(-0.2, 0.2, (30, 3)) + [0, 0, 0.3]
    positions = np.zeros((200, 3))
    positions[:, :2] = rng.uniform(-0.02, 0.02, (200, 2))
    camera = {"type": "orthographic"}
    s_in, s_out, t_io, coat, _ = REFERENCE.point_geometry(lights, positions, camera, 1.55, 0.05, 1.0)
    wi = (lights[None] - positions[:, None]).astype(np.float32)
    wi /= np.linalg.norm(wi, axis=-1, keepdims=True)
    wo = np.tile(np.float32([[0, 0, 1]]), (200, 1))
    np.testing.assert_allclose(s_in, model.refract_in(wi, 1.55), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(t_io, model.transmittance(wi, 1.55) * model.transmittance(wo, 1.55)[:, None], rtol=1e-6)
    np.testing.assert_allclose(coat, model.ggx_coat(wi, wo[:, None], 1.55, 0.05), rtol=1e-5, atol=1e-9)
    flat = REFERENCE.point_geometry(lights, positions, camera, 1.55, 0.05, 1.0, normal=np.tile([0.0, 0, 2.0], (200, 1)))
    for a, b in zip(flat[:4], (s_in, s_out, t_io, coat)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)


@pytest.fixture(scope="module")
def real_band(tmp_path_factory):
    """A real band: a simulated oak capture read as the fitter reads it, with the NumPy fit's parameters."""
    folder = tmp_path_factory.mktemp("kernels") / "oak"
    simulate_capture(folder, "oak", size=24)
    signal, geom = pipeline.read_orbit(folder)
    s_in, s_out = geom.refracted(1.55)
    t_io = geom.transmittance(1.55).astype(np.float32)
    with kernels.using("numpy"):
        band = fitting.fit_band(signal.copy(), geom, 1.55, fitting.prepare_rings(formats.load_capture(folder)),
                                fitting.FitOptions())
    weights = np.random.default_rng(4).uniform(0.2, 1.0, t_io.shape[:1] + (signal.shape[1],)).astype(np.float32)
    if t_io.shape[0] == 1:
        t_io = np.repeat(t_io, signal.shape[0], 0)
    return s_in, s_out, t_io, signal, (band.azimuth, band.elevation, band.log_beta), weights


def test_kernels_equal_numpy_on_a_real_band(compiled, real_band):
    compare_band(compiled, *real_band)


# Whole fits: the accuracy bench's captures at a small size (tests/bench/fit_accuracy.py CASES).
AGREEMENT_CASES = {
    "oak, planar": ("oak", {}, 1e-5),
    "oak, LED hoop + pinhole, radiance": ("oak", dict(camera="pinhole", camera_height_m=0.4, values="radiance",
                                                      intensity=0.05), 5e-4),
    "steep 10-30 deg": ("steep", {}, 1e-5),
}


@pytest.mark.parametrize("case", list(AGREEMENT_CASES))
def test_whole_fit_maps_agree_with_numpy(tmp_path, case):
    """The tolerance of docs/kernels.md: fit cases the same on >= 99.5% of pixels; fiber axes within
    0.5 degrees on >= 97% of pixels (the refinement's and the tail search's choices may flip where
    two fits are about as good), median within 0.01 degrees; k_d, k_f, width medians within 1e-3."""
    backend("llvm")
    preset, rig_options, pitch = AGREEMENT_CASES[case]
    truth = synth.synthesize(synth.NOISE_PRESETS[preset], 0, 24, 24, pitch)
    simulate.simulate(truth, rig.Rig(width=24, height=24, pixel_pitch_m=pitch, seed=0, **rig_options),
                      simulate.Noise(relative=0.02, seed=0), tmp_path / "c", dtype="float")
    for options in (fitting.thesis_options(), fitting.FitOptions()):
        a, ra = pipeline.fit_capture(tmp_path / "c", None, options, run=pipeline.RunOptions(backend="numpy"))
        b, rb = pipeline.fit_capture(tmp_path / "c", None, options, run=pipeline.RunOptions(backend="llvm"))
        assert (ra["backend"]["name"], rb["backend"]["name"]) == ("numpy", "llvm")
        dot = np.abs(np.sum(a.fiber_direction.astype(np.float64) * b.fiber_direction, -1))
        angle = np.degrees(np.arccos(np.clip(dot, 0, 1)))
        assert np.mean(a.extra["fit_case"] == b.extra["fit_case"]) >= 0.995
        assert np.mean(angle <= 0.5) >= 0.97 and np.median(angle) <= 0.01
        for name in ("diffuse", "fiber_color", "highlight_width"):
            x, y = getattr(a, name), getattr(b, name)
            rel = np.abs(x - y) / np.maximum(np.abs(x), 1e-3 * np.abs(x).max())
            assert np.median(rel) <= 1e-3, name


def test_auto_picks_llvm_where_it_loads():
    ok, _ = kernels.available("llvm")
    assert kernels.load("auto").name == ("llvm" if ok else "numpy")


def test_unknown_backend_is_refused():
    with pytest.raises(kernels.BackendUnavailable, match="unknown backend"):
        kernels.load("opencl")


def test_using_restores_the_active_backend():
    assert kernels.active().name == "numpy"
    with kernels.using("auto") as kern:
        assert kernels.active() is kern
    assert kernels.active().name == "numpy"


def test_a_fit_on_llvm_gives_mitsuba_its_thread_pool_back(tmp_path):
    """The fit runs Dr.Jit on one thread; the pool is Mitsuba's too, and a Mitsuba render in a process
    left at one thread deadlocks (drjit 1.5): the fit puts its size back."""
    ok, why = kernels.available("llvm")
    if not ok:
        pytest.skip(why)
    import drjit as dr
    before = dr.thread_count()
    simulate_capture(tmp_path / "cap", "oak", size=12)
    for name in ("llvm", "numpy"):                 # a NumPy fit after it leaves the pool alone
        pipeline.fit_capture(tmp_path / "cap", None, fitting.thesis_options(),
                             run=pipeline.RunOptions(backend=name, processes=1, threads=1))
        assert dr.thread_count() == before, name


def _fit_cli(capture, out, backend, env_extra):
    env = {**os.environ, **env_extra}
    return subprocess.run([sys.executable, "-m", "fitter", "fit", str(capture), "-o", str(out), "--fast",
                           "--backend", backend], capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)


@pytest.fixture(scope="module")
def small_capture(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli") / "oak"
    simulate_capture(folder, "oak", size=16)
    return folder


def test_fit_names_its_backend_in_the_report_and_last_line(small_capture, tmp_path):
    result = _fit_cli(small_capture, tmp_path / "maps", "auto", {})
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "maps" / "report.json").read_text())
    expected = "llvm" if kernels.available("llvm")[0] else "numpy"
    assert report["backend"]["name"] == expected and report["backend"]["requested"] == "auto"
    assert result.stderr.strip().splitlines()[-1].endswith(f"kernels {expected}")


def test_a_missing_backend_asked_for_is_one_line_and_exit_1(small_capture, tmp_path):
    """Without libLLVM (DRJIT_LIBLLVM_PATH naming no file), --backend llvm fails in one line and
    writes nothing; --backend auto falls back to NumPy."""
    no_llvm = {"DRJIT_LIBLLVM_PATH": str(tmp_path / "no-libLLVM.so")}
    result = _fit_cli(small_capture, tmp_path / "maps", "llvm", no_llvm)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "--backend llvm" in lines[0] and "libLLVM" in lines[0], result.stderr
    assert not (tmp_path / "maps").exists()
    result = _fit_cli(small_capture, tmp_path / "maps", "auto", no_llvm)
    assert result.returncode == 0, result.stderr
    assert json.loads((tmp_path / "maps" / "report.json").read_text())["backend"]["name"] == "numpy"


def test_cuda_missing_is_one_line_and_exit_1(small_capture, tmp_path):
    ok, why = kernels.available("cuda")
    if ok:
        pytest.skip("a CUDA GPU is present: test_kernels_equal_numpy_* [cuda] run instead")
    result = _fit_cli(small_capture, tmp_path / "maps", "cuda", {})
    assert result.returncode == 1
    assert len(result.stderr.strip().splitlines()) == 1 and "--backend cuda" in result.stderr


def test_reference_weights_are_whitening():
    """Weighted sums (weights w) are the unweighted sums of the data whitened by sqrt(w): the
    signal and T (so both bases) times sqrt(w), as issue 17's robust refits whiten a band."""
    s_in, s_out, t_io, signal, (az, el, lb), w = random_band(pixels=400)
    root = np.sqrt(w)
    white_signal, white_t = signal * root[..., None], t_io * root
    pairs = [(REFERENCE.colour_sums(s_in, s_out, t_io, signal, az, el, lb, w),
              REFERENCE.colour_sums(s_in, s_out, white_t, white_signal, az, el, lb)),
             (REFERENCE.lm_system(s_in, s_out, t_io, signal, az, el, lb, w),
              REFERENCE.lm_system(s_in, s_out, white_t, white_signal, az, el, lb)),
             (REFERENCE.signal_stats(signal, t_io, w)[1:], REFERENCE.signal_stats(white_signal, white_t)[1:])]
    widths = REFERENCE.width_sums(s_in, s_out, t_io, signal, az, el, (0.1,), w)[0]
    pairs.append((widths, REFERENCE.width_sums(s_in, s_out, white_t, white_signal, az, el, (0.1,))[0]))
    for weighted, whitened in pairs:
        for a, b in zip(weighted, whitened):
            assert_close("weighted vs whitened", a, b, 1e-5)


def test_two_fitting_threads_on_drjit_give_the_one_thread_maps(tmp_path):
    """Dr.Jit kernels traced from two fitting threads of one process at once: the same maps, and
    Dr.Jit's (the fitting threads do not fall back to NumPy, whose maps differ by rounding)."""
    backend("llvm")
    simulate_capture(tmp_path / "c", "oak", size=32)
    maps = [pipeline.fit_capture(tmp_path / "c", None, fitting.FitOptions(),
                                 run=pipeline.RunOptions(chunk_pixels=64, threads=threads, processes=1,
                                                         backend=name))[0]
            for threads, name in ((1, "llvm"), (2, "llvm"), (1, "numpy"))]
    for name in formats.MAP_NAMES:
        np.testing.assert_array_equal(getattr(maps[0], name), getattr(maps[1], name))
    assert not np.array_equal(maps[1].fiber_color, maps[2].fiber_color)


def test_worker_processes_report_the_backend_they_used(small_capture, tmp_path):
    """With worker processes, auto is resolved in each worker (the parent only probes); the
    report names the backend the workers ran, and --backend numpy keeps them on NumPy."""
    expected = "llvm" if kernels.available("llvm")[0] else "numpy"
    for requested, name in (("auto", expected), ("numpy", "numpy")):
        _, report = pipeline.fit_capture(small_capture, tmp_path / requested, fitting.thesis_options(),
                                         run=pipeline.RunOptions(processes=2, chunk_pixels=64, backend=requested))
        assert report["parallel"]["processes"] == 2
        assert report["backend"]["name"] == name and report["backend"]["requested"] == requested
