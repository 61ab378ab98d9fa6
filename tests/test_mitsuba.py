"""The Mitsuba 3 export (fitter/mitsuba.py), tested Mitsuba's way.

Chi^2 tests of the sampler (mitsuba.chi2, as Mitsuba's own BSDF tests do), the
plugin's eval against fitter.model, reciprocity, eval_pdf, sample weights, and
the exported scene against the NumPy renderer. The chi^2 tests need a JIT
variant (llvm_ad_rgb, LLVM 19); without one they fail and say why, or skip when
WOODSCAN_ALLOW_SKIP=1.
"""
from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fitter import formats, model
from fitter.sim import simulate, synth
from fitter import mitsuba as wm  # noqa: E402

wm.configure_llvm()  # before mitsuba/drjit are first imported
mi = pytest.importorskip("mitsuba")
dr = pytest.importorskip("drjit")

LLVM = wm.llvm_usable()
NO_LLVM = ("no usable LLVM 19 for drjit's llvm_ad_rgb (looked for libLLVM.so.19* in "
           f"{', '.join(wm.LLVM_CANDIDATES)}; set DRJIT_LIBLLVM_PATH)")
ALLOW_SKIP = os.environ.get("WOODSCAN_ALLOW_SKIP") == "1"


def _require_llvm():
    """The JIT tests fail without LLVM 19, so that CI (where scripts/setup installs libllvm19)
    cannot go green without running them; WOODSCAN_ALLOW_SKIP=1 makes them skip instead."""
    if LLVM:
        return
    if ALLOW_SKIP:
        pytest.skip(NO_LLVM)
    pytest.fail(f"{NO_LLVM}. scripts/setup installs libllvm19 when run as root; "
                "set WOODSCAN_ALLOW_SKIP=1 to skip the tests that need it", pytrace=False)


@pytest.fixture
def llvm():
    _require_llvm()


needs_llvm = pytest.mark.usefixtures("llvm")


def _variant(name):
    if name == "llvm_ad_rgb":
        _require_llvm()
    return wm.use_variant(name)


def _bsdf_dict(kd, kf, u, beta, ks=1.0, ior=1.55, alpha=0.05):
    return {"type": "woodscan",
            "diffuse": {"type": "rgb", "value": [float(v) for v in kd]},
            "fiber_color": {"type": "rgb", "value": [float(v) for v in kf]},
            "fiber_direction": {"type": "rgb", "value": [float(v) for v in u]},
            "highlight_width": float(beta), "coat_weight": float(ks),
            "ior": float(ior), "coat_roughness": float(alpha)}


def _hemisphere(rng, n):
    v = rng.standard_normal((n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v[:, 2] = np.abs(v[:, 2]) + 1e-3
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _eval(bsdf, wi, wo):
    """Vectorised eval (llvm) of one BSDF over rows of wi, wo (n, 3) -> (n, 3) numpy."""
    n = len(wi)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = mi.Vector3f(np.ascontiguousarray(wi.T, dtype=np.float32))
    value = bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(np.ascontiguousarray(wo.T, dtype=np.float32)))
    return np.array(value).T.reshape(n, 3)


# --------------------------------------------------------------------------- chi^2

CHI2_CASES = [(elev, beta, inc) for elev in (0.0, 30.0) for beta in (0.04, 0.3) for inc in (0.0, 45.0, 75.0)]


@needs_llvm
@pytest.mark.parametrize("elevation_deg,beta,incidence_deg", CHI2_CASES)
def test_chi2_mixture(elevation_deg, beta, incidence_deg, tmp_path, monkeypatch):
    """The full mixture (diffuse + fiber + coat): sample() draws from pdf()."""
    monkeypatch.chdir(tmp_path)
    _variant("llvm_ad_rgb")
    import mitsuba.chi2 as chi2
    u = model.fiber_axis(np.radians(35.0), np.radians(elevation_deg))
    bsdf = _bsdf_dict([0.15, 0.1, 0.05], [0.5, 0.35, 0.2], u, beta, ks=1.0, alpha=0.15)
    theta = np.radians(incidence_deg)
    wi = mi.Vector3f(float(np.sin(theta)), 0.0, float(np.cos(theta)))
    sample_func, pdf_func = chi2.BSDFAdapter("woodscan", bsdf, wi=wi)
    test = chi2.ChiSquareTest(domain=chi2.SphericalDomain(), sample_func=sample_func, pdf_func=pdf_func,
                              sample_dim=3, sample_count=1_000_000, res=101, ires=8)
    assert test.run(), test.messages


@needs_llvm
@pytest.mark.parametrize("elevation_deg,beta,incidence_deg",
                         [(0.0, 0.04, 45.0), (30.0, 0.3, 45.0), (30.0, 0.04, 75.0)])
def test_chi2_fiber_lobe_alone(elevation_deg, beta, incidence_deg, tmp_path, monkeypatch):
    """The fiber-highlight sampler on its own (no diffuse, no coat), where it cannot hide."""
    monkeypatch.chdir(tmp_path)
    _variant("llvm_ad_rgb")
    import mitsuba.chi2 as chi2
    u = model.fiber_axis(np.radians(-20.0), np.radians(elevation_deg))
    bsdf = _bsdf_dict([0, 0, 0], [0.5, 0.35, 0.2], u, beta, ks=0.0)
    theta = np.radians(incidence_deg)
    wi = mi.Vector3f(float(np.sin(theta) * 0.6), float(np.sin(theta) * 0.8), float(np.cos(theta)))
    sample_func, pdf_func = chi2.BSDFAdapter("woodscan", bsdf, wi=wi)
    test = chi2.ChiSquareTest(domain=chi2.SphericalDomain(), sample_func=sample_func, pdf_func=pdf_func,
                              sample_dim=3, sample_count=1_000_000, res=101, ires=8)
    assert test.run(), test.messages


@needs_llvm
def test_chi2_detects_a_wrong_pdf(tmp_path, monkeypatch):
    """The chi^2 check can fail: a distorted pdf is rejected."""
    monkeypatch.chdir(tmp_path)  # a failing ChiSquareTest writes chi2_data.py in the cwd
    _variant("llvm_ad_rgb")
    import mitsuba.chi2 as chi2
    u = model.fiber_axis(0.3, 0.2)
    bsdf = _bsdf_dict([0, 0, 0], [0.5, 0.35, 0.2], u, 0.1, ks=0.0)
    sample_func, pdf_func = chi2.BSDFAdapter("woodscan", bsdf, wi=mi.Vector3f(0.5, 0.0, float(np.sqrt(0.75))))

    def wrong_pdf(wo, *args):
        return pdf_func(wo, *args) * (1.6 * wo.z / dr.maximum(wo.z + 0.6, 1e-6))

    test = chi2.ChiSquareTest(domain=chi2.SphericalDomain(), sample_func=sample_func, pdf_func=wrong_pdf,
                              sample_dim=3, sample_count=1_000_000, res=101, ires=8)
    assert not test.run()


def _reachable_mass(wi, u, beta, ior):
    """The share of the highlight's Gaussian g(beta, psi_o + psi_i) over the fiber angles psi_o
    that the escape cone can reach (docs/mitsuba.md, the sampler)."""
    s_i = np.array([wi[0] / ior, wi[1] / ior, 0.0])
    s_i[2] = np.sqrt(1.0 - s_i[0] ** 2 - s_i[1] ** 2)
    psi_i = np.arcsin(np.clip(s_i @ u, -1, 1))
    gamma, critical = np.arccos(np.clip(u[2], -1, 1)), np.arcsin(1.0 / ior)
    psi_lo, psi_hi = np.pi / 2 - min(gamma + critical, np.pi), np.pi / 2 - max(gamma - critical, 0.0)
    scale = 1.0 / (beta * np.sqrt(2.0))
    return 0.5 * (math.erf((psi_hi + psi_i) * scale) - math.erf((psi_lo + psi_i) * scale))


def _grazing_case(lobes, index):
    """Seeded random parameters with light from 60 to 85 degrees incidence, from any azimuth.

    lobes: "mixture" (diffuse + fiber + coat, any parameters) or "fiber tail" (the fiber lobe
    alone, redrawn until the escape cone reaches only 1e-5 to 2 % of its Gaussian: a tilted
    fiber under grazing light). Returns (bsdf dict, wi, a one-line description)."""
    rng = np.random.default_rng([14, index, lobes == "fiber tail"])
    while True:
        elevation = 0.0 if rng.random() < 0.25 else rng.uniform(0.0, 40.0)
        u = model.canonical_axis(model.fiber_axis(rng.uniform(-np.pi, np.pi), np.radians(elevation)))
        beta, ior, alpha, ks = rng.uniform(0.03, 0.35), rng.uniform(1.3, 1.8), rng.uniform(0.05, 0.4), rng.uniform(0, 1)
        kd, kf = rng.uniform(0, 1, 3), rng.uniform(0.05, 1, 3)
        theta, phi = np.radians(rng.uniform(60.0, 85.0)), rng.uniform(-np.pi, np.pi)
        wi = [float(np.sin(theta) * np.cos(phi)), float(np.sin(theta) * np.sin(phi)), float(np.cos(theta))]
        mass = _reachable_mass(wi, u, beta, ior)
        if lobes == "mixture" or 1e-5 < mass < 0.02:
            break
    if lobes == "fiber tail":
        kd, ks = np.zeros(3), 0.0
    about = (f"u={np.round(u, 3).tolist()} beta={beta:.3f} ior={ior:.3f} alpha={alpha:.3f} ks={ks:.2f} "
             f"incidence={np.degrees(theta):.1f} deg, azimuth {np.degrees(phi):.0f} deg, reachable mass {mass:.2g}")
    return _bsdf_dict(kd, kf, u, beta, ks, ior, alpha), wi, about


GRAZING_CASES = [("fiber tail", i) for i in range(6)] + [("mixture", i) for i in range(4)]


@needs_llvm
@pytest.mark.parametrize("lobes,index", GRAZING_CASES)
def test_chi2_grazing_light_random_parameters(lobes, index, tmp_path, monkeypatch):
    """sample() draws from pdf() at grazing light (60-85 degrees), random fibers and finishes.

    Tilted fibers under grazing light put the angles that can leave the finish in the tail of
    the highlight's Gaussian, where a float32 inverse CDF draws from a distorted density
    (or, below 1e-3 of the mass, drew from the whole Gaussian and lost almost every draw).
    ires=16 (points per cell and axis where the test integrates pdf()), as Mitsuba's own tests
    use for hard lobes: at ChiSquareTest's default of 4 that integration, not the sampler, fails
    near the horizon, for Mitsuba's roughconductor too (tests/bench/mitsuba_chi2_grazing.py)."""
    monkeypatch.chdir(tmp_path)
    _variant("llvm_ad_rgb")
    import mitsuba.chi2 as chi2
    bsdf, wi, about = _grazing_case(lobes, index)
    sample_func, pdf_func = chi2.BSDFAdapter("woodscan", bsdf, wi=mi.Vector3f(*wi))
    test = chi2.ChiSquareTest(domain=chi2.SphericalDomain(), sample_func=sample_func, pdf_func=pdf_func,
                              sample_dim=3, sample_count=2_000_000, res=101, ires=16)
    # Ten cases: each is held to the Sidak share of a 1% family-wise significance level.
    assert test.run(0.01, test_count=len(GRAZING_CASES)), f"{about}\n{test.messages}"
    if lobes == "fiber tail":  # and its draws leave the finish: none is wasted
        assert float(test.histogram_sum[0]) > 0.999, f"{about}\n{test.messages}"


# --------------------------------------------------------------------------- eval, pdf, sample

def _random_case(rng):
    kd = rng.uniform(0, 1, 3)
    kf = rng.uniform(0, 1, 3)
    u = model.canonical_axis(model.fiber_axis(rng.uniform(-np.pi, np.pi), rng.uniform(0, np.radians(40))))
    return kd, kf, u, rng.uniform(0.03, 0.35), rng.uniform(1.3, 1.8), rng.uniform(0.03, 0.4), rng.uniform(0, 1)


@pytest.mark.parametrize("variant", ["llvm_ad_rgb", "scalar_rgb"])
def test_eval_matches_numpy_model(variant):
    """eval == docs/spec.md section 2 (fitter.model) times cos(theta_o), within 1e-4 relative."""
    _variant(variant)
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(8):
        kd, kf, u, beta, ior, alpha, ks = _random_case(rng)
        bsdf = mi.load_dict(_bsdf_dict(kd, kf, u, beta, ks, ior, alpha))
        n = 400 if variant == "llvm_ad_rgb" else 40
        wi = _hemisphere(rng, n).astype(np.float32).astype(np.float64)
        wo = _hemisphere(rng, n).astype(np.float32).astype(np.float64)
        ref = model.wood_brdf(wi, wo, kd, kf, u, beta, ior, alpha, ks) * wo[:, 2:3]
        if variant == "llvm_ad_rgb":
            got = _eval(bsdf, wi, wo)
        else:
            got = np.array([np.array(bsdf.eval(mi.BSDFContext(), _scalar_si(a), mi.Vector3f(*b)))
                            for a, b in zip(wi, wo)])
        # float32 against float64: relative error, with a floor far below any visible value
        err = np.abs(got - ref) / np.maximum(np.abs(ref), 1e-4)
        worst = max(worst, float(err.max()))
    assert worst < 1e-4, worst


def _scalar_si(wi):
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = mi.Vector3f(*[float(v) for v in wi])
    return si


@needs_llvm
def test_below_the_surface_is_black():
    _variant("llvm_ad_rgb")
    bsdf = mi.load_dict(_bsdf_dict([0.5] * 3, [0.5] * 3, [1, 0, 0], 0.1))
    rng = np.random.default_rng(3)
    wi = _hemisphere(rng, 100)
    wo = _hemisphere(rng, 100) * [1, 1, -1]
    assert np.all(_eval(bsdf, wi, wo) == 0)
    assert np.all(_eval(bsdf, wo, wi) == 0)


@needs_llvm
def test_reciprocity():
    """f_r(wi, wo) = f_r(wo, wi): eval(wi, wo) / cos_o == eval(wo, wi) / cos_i."""
    _variant("llvm_ad_rgb")
    rng = np.random.default_rng(11)
    for _ in range(5):
        kd, kf, u, beta, ior, alpha, ks = _random_case(rng)
        bsdf = mi.load_dict(_bsdf_dict(kd, kf, u, beta, ks, ior, alpha))
        wi, wo = _hemisphere(rng, 500), _hemisphere(rng, 500)
        forward = _eval(bsdf, wi, wo) / wo[:, 2:3].astype(np.float32)
        backward = _eval(bsdf, wo, wi) / wi[:, 2:3].astype(np.float32)
        np.testing.assert_allclose(forward, backward, rtol=2e-4, atol=1e-6)


@needs_llvm
def test_eval_pdf_agrees_with_eval_and_pdf():
    _variant("llvm_ad_rgb")
    rng = np.random.default_rng(5)
    kd, kf, u, beta, ior, alpha, ks = _random_case(rng)
    bsdf = mi.load_dict(_bsdf_dict(kd, kf, u, beta, ks, ior, alpha))
    n = 1000
    wi, wo = _hemisphere(rng, n), _hemisphere(rng, n)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = mi.Vector3f(wi.T.astype(np.float32))
    wo_mi = mi.Vector3f(wo.T.astype(np.float32))
    ctx = mi.BSDFContext()
    value, pdf = bsdf.eval_pdf(ctx, si, wo_mi)
    np.testing.assert_allclose(np.array(value), np.array(bsdf.eval(ctx, si, wo_mi)), rtol=1e-6, atol=0)
    np.testing.assert_allclose(np.array(pdf), np.array(bsdf.pdf(ctx, si, wo_mi)), rtol=1e-6, atol=0)
    assert np.all(np.array(pdf) > 0)


@needs_llvm
@pytest.mark.parametrize("incidence_deg", [0.0, 45.0, 75.0, 89.0])
def test_sample_weights_finite_and_unbiased(incidence_deg):
    """Weights are finite and equal eval/pdf at the sampled direction; their mean (the
    directional albedo by importance sampling) matches uniform-hemisphere integration of eval."""
    _variant("llvm_ad_rgb")
    rng = np.random.default_rng(int(incidence_deg))
    u = model.fiber_axis(0.4, np.radians(20))
    bsdf = mi.load_dict(_bsdf_dict([0.4, 0.3, 0.2], [0.3, 0.2, 0.1], u, 0.15, ks=1.0, alpha=0.2))
    n = 400_000
    theta = np.radians(incidence_deg)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = mi.Vector3f(float(np.sin(theta)), 0.0, float(np.cos(theta)))
    s1 = mi.Float(rng.random(n).astype(np.float32))
    s2 = mi.Point2f(rng.random((2, n)).astype(np.float32))
    ctx = mi.BSDFContext()
    bs, weight = bsdf.sample(ctx, si, s1, s2)
    weight = np.array(weight)
    assert np.isfinite(weight).all() and (weight >= 0).all()
    pdf = np.array(bs.pdf)
    ok = pdf > 0
    assert ok.mean() > 0.9
    value = np.array(bsdf.eval(ctx, si, bs.wo)).T
    np.testing.assert_allclose(weight.T[ok], value[ok] / pdf[ok, None], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(np.array(bsdf.pdf(ctx, si, bs.wo))[ok], pdf[ok], rtol=1e-4)
    albedo_is = weight.mean(axis=1)
    # Uniform hemisphere: estimator 2 pi * eval.
    wo = mi.warp.square_to_uniform_hemisphere(mi.Point2f(rng.random((2, n)).astype(np.float32)))
    albedo_uniform = 2 * np.pi * np.array(bsdf.eval(ctx, si, wo)).mean(axis=1)
    np.testing.assert_allclose(albedo_is, albedo_uniform, rtol=0.03)
    assert albedo_is.max() < 1.0  # energy: a finish over wood reflects less than it receives


# --------------------------------------------------------------------------- scenes

@pytest.fixture(scope="module")
def maps_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("maps") / "maps"
    maps = synth.synthesize("tilted", 5, 24, 16)
    maps.extra.pop("normal", None)          # a flat sample: the export applies a normal map where there is one
    formats.write_maps(maps, folder)
    return folder


def _point_light(position, intensity=0.01):
    return {"type": "point", "position": list(position), "intensity": [intensity] * 3}


def test_exported_flat_sample_matches_numpy_renderer(maps_dir, tmp_path):
    """Same maps, same point light: Mitsuba's render == fitter.sim.simulate.render_light
    (frames, UV orientation, texture read, camera, 1/d^2)."""
    mi_ = wm.use_variant()
    maps = formats.load_maps(maps_dir)
    position = [0.12, 0.05, 0.17]
    scene = wm.export_scene(maps_dir, tmp_path / "scene", spp=4, light=_point_light(position),
                            environment=0.0, texture_filter="nearest")
    assert scene.is_file() and (tmp_path / "scene" / "maps" / "diffuse.exr").is_file()
    image = wm.render_array(tmp_path / "scene", spp=4, variant=mi_.variant())
    ref = simulate.render_light(maps, formats.Light("x", position_m=np.array(position), intensity=np.full(3, 0.01)),
                                {"type": "orthographic"})
    rel = np.abs(image - ref) / np.maximum(ref, 1e-3 * ref.max())
    assert image.shape == ref.shape
    assert float(np.mean(rel)) < 0.01, float(np.mean(rel))
    assert float(np.mean(rel.max(axis=-1) < 0.02)) > 0.95


def test_render_scene_writes_png(maps_dir, tmp_path):
    wm.export_scene(maps_dir, tmp_path / "scene", spp=2, camera="perspective", environment=0.05)
    png = tmp_path / "out" / "render.png"
    wm.render_scene(tmp_path / "scene", png, spp=2)
    image = formats.read_image(png)
    assert image.shape == (16, 24, 3) and image.max() > 0


def test_bad_maps_name_the_file_and_leave_nothing(tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "maps.json").write_text('{"format": "woodscan-maps", "version": 1, "width": 4, "height": 4, '
                                   '"maps": {"diffuse": "d.exr", "fiber_color": "c.exr", '
                                   '"fiber_direction": "f.exr", "highlight_width": "h.exr"}}')
    with pytest.raises(formats.FormatError, match="d.exr"):
        wm.export_scene(bad, tmp_path / "scene")
    assert not (tmp_path / "scene").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".scene")]
    from fitter import cli
    assert cli.main(["mitsuba", str(bad), "-o", str(tmp_path / "scene2")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "d.exr" in err[0]
    assert not (tmp_path / "scene2").exists()


def test_cli_exports_and_renders(maps_dir, tmp_path):
    from fitter import cli
    png = tmp_path / "r.png"
    assert cli.main(["mitsuba", str(maps_dir), "-o", str(tmp_path / "scene"), "--render", str(png), "--spp", "2",
                     "-q"]) == 0
    assert (tmp_path / "scene" / "scene.xml").is_file() and png.is_file()


def test_export_meshes_quad_matches_flat_sample(maps_dir, tmp_path):
    """A Blender-style quad (UV v up, world matrix, camera matrix looking down -Z) through
    export_meshes renders the same image as export_scene's flat sample."""
    mi_ = wm.use_variant()
    maps = formats.load_maps(maps_dir)
    hx, hy = 0.5 * maps.width * maps.pixel_pitch_m, 0.5 * maps.height * maps.pixel_pitch_m
    # The quad is modelled at unit size and scaled by its world matrix.
    quad = {"name": "sample quad", "positions": np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float),
            "indices": np.array([[0, 1, 2], [0, 2, 3]]), "uvs": np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float),
            "normals": np.tile([0.0, 0.0, 1.0], (4, 1)), "matrix": np.diag([hx, hy, 1.0, 1.0])}
    camera_matrix = np.eye(4)
    camera_matrix[2, 3] = 0.01
    camera = {"type": "orthographic", "matrix": camera_matrix, "half_size": [hx, hy]}
    light = _point_light([0.1, -0.08, 0.15])
    wm.export_meshes(tmp_path / "meshes", [quad], camera, [light], maps_dir, spp=4,
                     resolution=(maps.width, maps.height), environment=0.0, texture_filter="nearest")
    assert (tmp_path / "meshes" / "meshes" / "sample_quad.ply").is_file()
    wm.export_scene(maps_dir, tmp_path / "flat", spp=4, light=light, environment=0.0, texture_filter="nearest")
    a = wm.render_array(tmp_path / "meshes", 4, variant=mi_.variant())
    b = wm.render_array(tmp_path / "flat", 4, variant=mi_.variant())
    np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-6 * b.max())


def _placed_render(maps_dir, tmp_path, name, rotation_deg, light_azimuth_deg, box=False):
    """A 32 mm plane, UVs in metres, wearing a 16 mm scan placed at real size (2 x 2 tiles), under a
    directional light at 50 deg; overhead orthographic camera, one pixel per texel."""
    half = 0.016
    xy = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    plane = {"name": "plane", "positions": np.c_[xy, np.zeros(4)], "indices": np.array([[0, 1, 2], [0, 2, 3]]),
             "uvs": xy + half, "normals": np.tile([0.0, 0.0, 1.0], (4, 1)),
             "placement": {"metres_per_uv": 1.0, "scale": 1.0, "rotation_deg": rotation_deg, "box": box}}
    camera_matrix = np.eye(4)
    camera_matrix[2, 3] = 0.05
    phi, theta = np.radians(light_azimuth_deg), np.radians(50.0)
    light = {"type": "directional", "direction": [np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                                                  np.cos(theta)], "irradiance": [1.0, 1.0, 1.0]}
    scene = wm.export_meshes(tmp_path / name, [plane], {"type": "orthographic", "matrix": camera_matrix,
                                                        "half_size": [half, half]}, [light], maps_dir, spp=4,
                             resolution=(32, 32), environment=0.0, texture_filter="nearest")
    assert 'value="repeat"' in scene.read_text()
    return wm.render_array(tmp_path / name, 4, variant=wm.use_variant().variant())


def test_export_meshes_places_the_scan_as_the_material_does(tmp_path):
    """The material's placement reaches the Mitsuba scene (issue 15): the scan at its real size,
    repeated (each of the 2 x 2 tiles renders alike under a directional light); turned by the grain
    rotation with its fiber directions (the plane and its light turned by 90 deg render the same
    image turned); box projection of a flat plane is the UV placement of UVs in metres."""
    maps_dir = tmp_path / "maps"
    maps = synth.synthesize("tilted", 5, 16, 16, pixel_pitch_m=1e-3)
    maps.extra.pop("normal", None)
    formats.write_maps(maps, maps_dir)
    plain = _placed_render(maps_dir, tmp_path, "plain", 0.0, 0.0)
    assert plain.max() > 0
    np.testing.assert_allclose(plain[:16, :16], plain[16:, 16:], rtol=1e-4, atol=1e-6 * plain.max())
    np.testing.assert_allclose(plain[:16, 16:], plain[16:, :16], rtol=1e-4, atol=1e-6 * plain.max())
    turned = _placed_render(maps_dir, tmp_path, "turned", 90.0, 90.0)
    np.testing.assert_allclose(turned, np.rot90(plain, 1), rtol=2e-3, atol=1e-5 * plain.max())
    assert np.abs(turned - plain).max() > 0.05 * plain.max()       # the scan did turn
    boxed = _placed_render(maps_dir, tmp_path, "boxed", 0.0, 0.0, box=True)
    np.testing.assert_allclose(boxed, plain, rtol=1e-4, atol=1e-6 * plain.max())


def test_place_mesh_leaves_a_filling_scan_alone_and_splits_box_faces():
    quad = {"name": "q", "positions": np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float),
            "indices": np.array([[0, 1, 2], [0, 2, 3]]), "uvs": np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)}
    assert wm.place_mesh(quad, (0.1, 0.1)) is quad
    placed = wm.place_mesh(quad, (0.5, 0.25), metres_per_uv=2.0, scale=2.0)
    np.testing.assert_allclose(placed["uvs"], quad["uvs"] * [2.0, 4.0])
    boxed = wm.place_mesh(quad, (1.0, 1.0), box=True)
    assert len(boxed["positions"]) == 6 and boxed["indices"].tolist() == [[0, 1, 2], [3, 4, 5]]
    np.testing.assert_allclose(boxed["uvs"], boxed["positions"][:, :2])


def test_llvm_variant_loads():
    """llvm_ad_rgb loads and evaluates the plugin: the variant the chi^2 tests and renders need.
    Fails without LLVM 19 (skips with WOODSCAN_ALLOW_SKIP=1)."""
    _require_llvm()
    mi_ = wm.use_variant()
    assert mi_.variant() == "llvm_ad_rgb"
    bsdf = mi_.load_dict(_bsdf_dict([0.4, 0.3, 0.2], [0.3, 0.2, 0.1], [1, 0, 0], 0.1))
    value = _eval(bsdf, np.array([[0.5, 0.0, np.sqrt(0.75)]] * 4), np.array([[-0.5, 0.1, np.sqrt(0.74)]] * 4))
    assert np.isfinite(value).all() and (value > 0).all()


def test_import_fitter_does_not_import_mitsuba():
    import subprocess
    code = "import sys, fitter, fitter.mitsuba; assert 'mitsuba' not in sys.modules, 'imported'; print('ok')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.returncode == 0, out.stderr


def test_exported_normal_map_matches_numpy_relief_renderer(tmp_path):
    """Maps with a normal map (issue 17: the fitter's normal.exr, (n + 1) / 2 tangent space): the
    export wraps the BSDF in Mitsuba's normalmap, and its render equals the NumPy simulator's
    relief shading (fitter.sim.relief: the same frame) under the same light."""
    from fitter.sim import relief
    mi_ = wm.use_variant()
    maps = synth.synthesize("tilted", 5, 24, 16)
    assert "normal" in maps.extra and not np.all(maps.extra["normal"] == np.float32([0.5, 0.5, 1.0]))
    folder = tmp_path / "maps"
    formats.write_maps(maps, folder)
    maps = formats.load_maps(folder)
    position = [0.12, 0.05, 0.17]
    scene = wm.export_scene(folder, tmp_path / "scene", spp=4, light=_point_light(position), environment=0.0,
                            texture_filter="nearest")
    assert 'type="normalmap"' in scene.read_text()
    image = wm.render_array(tmp_path / "scene", spp=4, variant=mi_.variant())
    light = formats.Light("x", position_m=np.array(position), intensity=np.full(3, 0.01))
    ref = simulate.render_light(maps, light, {"type": "orthographic"}, surface=relief.Relief(normals=True))
    flat = simulate.render_light(maps, light, {"type": "orthographic"})
    rel = np.abs(image - ref) / np.maximum(ref, 1e-3 * ref.max())
    assert float(np.mean(rel)) < 0.01, float(np.mean(rel))
    assert float(np.mean(np.abs(flat - ref) / np.maximum(ref, 1e-3 * ref.max()))) > 0.02   # the normals show
