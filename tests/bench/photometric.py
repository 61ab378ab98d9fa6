"""Real-photograph problems on simulated captures (issue 17): normals, shadows, model selection,
and held-out relighting against trimmed Lambertian photometric stereo.

    .venv/bin/python tests/bench/photometric.py [--size 48] [--noise 0.02] [--cases a,b]

Every case is a radiance capture (distant lights, camera overhead, 2% noise) of the NumPy
simulator, with relief (fitter/sim/relief.py: each pixel shaded in its normal's frame) and cast
shadows where the case says so. Each is fitted with all its lights (normal error against
truth/normal, fiber targets where there are fibers, the share of pixels called diffuse and with
k_f = 0), and on the even lights only, to relight the odd ones: the median over pixels of the
relative RMS error against the odd photographs (radiance), for this fit and for the trimmed Lambertian
photometric stereo of lab.baselines (each pixel's darkest 20% and brightest 5% dropped). Prints a
Markdown table, then one JSON line; writes out/photometric.json.
"""
import argparse
import dataclasses
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from lab import baselines, evaluate
from fitter import fitting, formats, geometry, pipeline
from fitter.sim import relief, rig, simulate, synth


def stone(size, pitch, seed=0, slope=0.06):
    """An isotropic stone-like relief: grey-brown Lambertian + coat, k_f = 0, a fractal height map."""
    rng = np.random.default_rng(seed)
    height = (synth.fractal_noise(rng, (size, size), 3, 3) - 0.5) * slope * size * pitch     # slopes ~ slope
    tone = 0.35 + 0.25 * synth.fractal_noise(rng, (size, size), 6, 2)
    diffuse = np.stack([tone, 0.9 * tone, 0.8 * tone], -1).astype(np.float32)
    normal = geometry.height_normals(height.astype(np.float32), pitch)
    return formats.WoodMaps(diffuse, np.zeros_like(diffuse), np.tile(np.float32([1, 0, 0]), (size, size, 1)),
                            np.full((size, size), 0.2, np.float32), pitch, 1.55,
                            extra={"height": height.astype(np.float32), "normal": geometry.encode_normal(normal)})


def rings(incidences, count):
    return [rig.Ring(count=count, incidence_deg=float(i), radius_m=float("inf"), phase_deg=7.0 * k)
            for k, i in enumerate(incidences)]


CASES = {
    # name: (maps, rig rings, relief or None)
    "planar wood (oak), 1 ring": (lambda s: synth.synthesize(synth.NOISE_PRESETS["oak"], 0, s, s, 1e-5),
                                  rings([60], 100), None),
    "relief wood (oak_quartered x3), 1 ring, shadows": (lambda s: synth.synthesize("oak_quartered", 0, s, s, 2e-5),
                                                        rings([60], 100), relief.Relief(True, True, 3.0)),
    "relief wood (oak_quartered x3), 3 rings, shadows": (lambda s: synth.synthesize("oak_quartered", 0, s, s, 2e-5),
                                                         rings([30, 45, 60], 60), relief.Relief(True, True, 3.0)),
    "isotropic stone relief, 10 rings 5-85 deg, shadows": (lambda s: stone(s, 2e-5),
                                                           rings(np.linspace(5, 85, 10), 24), relief.Relief(True, True, 1.0)),
}


# The fit as it was before issue 17: no robust weights, no model selection, no normals, the old fill.
BEFORE = fitting.FitOptions(robust_iterations=0, select_lobe=False, fit_normals=False, fill_share=0.0)


def half_capture(folder, target, keep):
    """A copy of capture ``folder``'s capture.json with only the lights ``keep`` (indices), its images linked."""
    capture = formats.load_capture(folder)
    target.mkdir(parents=True)
    for light in [capture.lights[k] for k in keep]:
        (target / light.file).symlink_to((Path(folder) / light.file).resolve())
    half = dataclasses.replace(capture, folder=target, lights=[capture.lights[k] for k in keep],
                               extra={k: v for k, v in capture.extra.items() if k not in ("truth", "light_count")})
    formats.write_capture_json(half, target)
    return target


def run(size, noise, names, workdir):
    rows = []
    for name in names:
        make, ring_list, surface = CASES[name]
        truth = make(size)
        capture = Path(workdir) / f"case{len(rows)}"
        simulate.simulate(truth, rig.Rig(rings=ring_list, width=size, height=size, pixel_pitch_m=truth.pixel_pitch_m,
                                         values="radiance"),
                          simulate.Noise(relative=noise, seed=1), capture, dtype="float", surface=surface)
        truth = formats.load_maps(capture / "truth")
        row = {"case": name, "lights": sum(r.count for r in ring_list)}
        start = time.perf_counter()
        maps, report = pipeline.fit_capture(capture, None, fitting.FitOptions())
        row["fit_s"] = round(time.perf_counter() - start, 2)
        start = time.perf_counter()
        before, before_report = pipeline.fit_capture(capture, None, BEFORE)
        row["fit_s_before"] = round(time.perf_counter() - start, 2)
        true_n = evaluate.surface_normals(truth)
        true_n = np.broadcast_to(np.float64([0, 0, 1]), (size, size, 3)) if true_n is None else true_n
        fit_n = evaluate.surface_normals(maps)
        fit_n = np.broadcast_to(np.float64([0, 0, 1]), (size, size, 3)) if fit_n is None else fit_n
        error = np.degrees(np.arccos(np.clip(np.sum(fit_n * true_n, -1), -1, 1)))
        tilt = np.degrees(np.arccos(np.clip(true_n[..., 2], -1, 1)))
        row.update(normal_deg_median=float(np.median(error)), normal_deg_p95=float(np.percentile(error, 95)),
                   tilt_deg_median=float(np.median(tilt)), tilt_deg_p95=float(np.percentile(tilt, 95)),
                   diffuse_share=report["fit_cases"]["diffuse"],
                   kf_zero_share=float(np.mean(maps.fiber_color.max(-1) == 0)),
                   kf_mean=float(maps.fiber_color.mean()),
                   dropped_share=report["robust"]["dropped_share"],
                   diffuse_share_before=before_report["fit_cases"]["diffuse"],
                   kf_zero_share_before=float(np.mean(before.fiber_color.max(-1) == 0)))
        if truth.fiber_color.max() > 0:
            s = evaluate.score(maps, truth)
            row.update(fiber_deg_median=s["fiber_deg_median"], fiber_deg_p95=s["fiber_deg_p95"],
                       kd_rel_median=s["diffuse_rel_median"], kf_rel_median=s["fiber_color_rel_median"])
            b = evaluate.score(before, truth)
            row.update(fiber_deg_median_before=b["fiber_deg_median"], fiber_deg_p95_before=b["fiber_deg_p95"])
        # Held-out relighting: fit on the even lights, relight the odd ones.
        n = row["lights"]
        fit_half = half_capture(capture, Path(workdir) / f"half{len(rows)}", range(0, n, 2))
        observed, geom = pipeline.read_orbit(capture)
        odd = np.arange(1, n, 2)
        observed_odd, wi_odd = observed[:, odd], geom.wi[:, odd]
        half_maps, _ = pipeline.fit_capture(fit_half, None, fitting.FitOptions())
        # In radiance (times wi_z): what the held-out photographs show.
        cos = wi_odd[..., 2:3]
        observed_odd = observed_odd * cos
        ours = evaluate.heldout_error(evaluate.relit(half_maps, wi_odd, (0.0, 0.0, 1.0)) * cos, observed_odd)
        half_before, _ = pipeline.fit_capture(fit_half, None, BEFORE)
        old = evaluate.heldout_error(evaluate.relit(half_before, wi_odd, (0.0, 0.0, 1.0)) * cos, observed_odd)
        even_signal, even_geom = pipeline.read_orbit(fit_half)
        normal, albedo = baselines.trimmed_lambertian(even_signal, even_geom.wi)
        base = evaluate.heldout_error(baselines.lambertian_predict(normal, albedo, wi_odd) * cos, observed_odd)
        row.update(heldout_ours=float(np.median(ours)), heldout_lambertian=float(np.median(base)),
                   heldout_before=float(np.median(old)))
        rows.append(row)
        print(f"# {name}: normal {row['normal_deg_median']:.2f}/{row['normal_deg_p95']:.2f} deg, held-out "
              f"{row['heldout_ours']:.3f} vs {row['heldout_lambertian']:.3f}, {row['fit_s']} s", file=sys.stderr)
    return rows


def table(rows):
    lines = ["| case | lights | tilt median / p95 | normal error median / p95 | diffuse (before) | k_f = 0 (before) "
             "| fiber median / p95 (before) | held-out error: ours (before) | trimmed Lambertian PS | fit s (before) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        fiber = (f"{r['fiber_deg_median']:.2f} / {r['fiber_deg_p95']:.2f} deg ({r['fiber_deg_median_before']:.2f} / "
                 f"{r['fiber_deg_p95_before']:.2f})" if "fiber_deg_median" in r else "-")
        lines.append(f"| {r['case']} | {r['lights']} | {r['tilt_deg_median']:.1f} / {r['tilt_deg_p95']:.1f} deg | "
                     f"{r['normal_deg_median']:.2f} / {r['normal_deg_p95']:.2f} deg | {100 * r['diffuse_share']:.1f}% "
                     f"({100 * r['diffuse_share_before']:.1f}%) | {100 * r['kf_zero_share']:.1f}% "
                     f"({100 * r['kf_zero_share_before']:.1f}%) | {fiber} | {r['heldout_ours']:.3f} "
                     f"({r['heldout_before']:.3f}) | {r['heldout_lambertian']:.3f} | {r['fit_s']:.1f} ({r['fit_s_before']:.1f}) |")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=48)
    parser.add_argument("--noise", type=float, default=0.02)
    parser.add_argument("--cases", default=",".join(str(i) for i in range(len(CASES))),
                        help="comma-separated case numbers (0-based) of CASES")
    args = parser.parse_args(argv)
    names = [list(CASES)[int(i)] for i in args.cases.split(",")]
    workdir = tempfile.mkdtemp(prefix="woodscan-photometric-")
    try:
        rows = run(args.size, args.noise, names, workdir)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    print(table(rows))
    print(json.dumps(rows))
    out = Path(__file__).resolve().parents[2] / "out"
    out.mkdir(exist_ok=True)
    (out / "photometric.json").write_text(json.dumps({"size": args.size, "noise": args.noise, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
