"""The experiments of issue 7: side by side with prior work, the rig design study and
the clustering speed-up. Each returns a JSON-ready dict; ``tests/bench/*.py`` run
them at benchmark sizes and ``python -m lab.bench_report`` draws them.

Every number is measured here, on simulated captures of :mod:`fitter.sim.synth`
presets with the orbit simulator (100 LEDs on one ring at 60 degrees unless a
sweep changes it). Fit times are single-threaded wall-clock seconds.
"""
from __future__ import annotations

import copy
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from lab import baselines, cluster, evaluate
from fitter import fitting, formats, pipeline
from fitter.sim import rig, simulate, synth

PRESETS = ("oak", "walnut", "maple", "mahogany", "tilted")
NOISES = (0.0, 0.01, 0.02, 0.05)
HIST_EDGES = np.concatenate([[0.0], np.geomspace(1e-4, 1.0, 81)])   # re-render error buckets (Fig. 4.17)
THESIS_IMAGE = (4752, 3158)                     # thesis Fig. 4.11 camera frame
METHODS = (("thesis", fitting.thesis_options), ("thesis+LM", fitting.FitOptions))   # name, options factory
ONE_THREAD = pipeline.RunOptions(threads=1)     # timings of one core
HALF_RGB_BYTES = 6                              # one half-float RGB pixel


def _simulate(truth, the_rig, noise, folder, lights=None, nominal=None):
    """An orbit capture; with ``lights`` (perturbed) the images use them but capture.json
    records ``nominal``: the fitter gets positions the rig was meant to have."""
    if lights is None:
        simulate.simulate(truth, the_rig, simulate.Noise(relative=noise, seed=the_rig.seed), folder, dtype="float")
        return Path(folder)
    simulate.simulate_lights(truth, lights, the_rig.camera_json(), the_rig.values,
                             simulate.Noise(relative=noise, seed=the_rig.seed), folder, dtype="float")
    path = Path(folder) / "capture.json"
    doc = json.loads(path.read_text())
    doc["lights"] = [light.to_json() for light in nominal]
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return Path(folder)


def _scores(fitted, truth, region=None):
    out = evaluate.score(fitted, truth, region)
    fiber = truth.fiber_color.mean(-1) > 0
    region = fiber if region is None else region & fiber
    rerender = evaluate.rerender_error(fitted, truth)[region]
    out["rerender_median"] = float(np.median(rerender))
    out["rerender_hist"] = np.histogram(np.minimum(rerender, HIST_EDGES[-1] - 1e-9), HIST_EDGES)[0].tolist()
    return out


def _pixel_maps(maps, pixels):
    """A (1, P) WoodMaps of the given flat pixels."""
    take = lambda a: a.reshape((-1,) + a.shape[2:])[pixels][None]  # noqa: E731
    return formats.WoodMaps(take(maps.diffuse), take(maps.fiber_color), take(maps.fiber_direction),
                            take(maps.highlight_width), maps.pixel_pitch_m, maps.ior)


def comparison(size=32, presets=PRESETS, noises=NOISES, blackbox_pixels=24, seed=0, log=print):
    """SRM05, black box, thesis, thesis+LM and clustered on the same synthetic samples."""
    rows = []
    wi_dense = baselines.dense_hemisphere()
    wo = np.array([[0.0, 0.0, 1.0]], np.float32)
    with tempfile.TemporaryDirectory(prefix="woodscan-compare-") as workdir:
        for preset in presets:
            truth = synth.synthesize(preset, seed, size, size)
            truth = simulate.shaded_truth(truth)                 # simulated flat: no normal map
            pixels = size * size
            fiber = np.flatnonzero(truth.fiber_color.mean(-1).reshape(-1) > 0)
            rng = np.random.default_rng(seed)
            sub = np.sort(rng.choice(fiber, min(blackbox_pixels, fiber.size), replace=False))
            for noise in noises:
                the_rig = rig.Rig(width=size, height=size, seed=seed)
                capture = _simulate(truth, the_rig, noise, Path(workdir) / f"{preset}_{noise}")
                case = {"preset": preset, "noise": noise}

                def add(method, maps, seconds, lights, fitted_pixels=pixels, region_maps=None, **extra):
                    row = dict(case, method=method, seconds=seconds, lights=lights,
                               s_per_megapixel=seconds / fitted_pixels * 1e6, **extra)
                    if region_maps is None:
                        row.update(_scores(maps, truth))
                    else:
                        row.update(_scores(maps, region_maps))
                    rows.append(row)
                    log(f"# {preset:<9} noise {noise:<5} {method:<22} fiber {row['fiber_deg_median']:.3f} deg, "
                        f"width {100 * row['width_rel_median']:.1f}%, re-render median "
                        f"{100 * row['rerender_median']:.2f}%, {row['s_per_megapixel']:.1f} s/Mpx")

                for method, options in METHODS:
                    maps, report = pipeline.fit_capture(capture, None, options(), run=ONE_THREAD)
                    add(method, maps, report["timings"]["fit_s"], len(the_rig.lights()))
                    if method == "thesis+LM":
                        add("thesis+LM (black-box pixels)", _pixel_maps(maps, sub), report["timings"]["fit_s"],
                            len(the_rig.lights()), region_maps=_pixel_maps(truth, sub))
                maps, report = cluster.fit_capture(capture, fitting.FitOptions())
                add("clustered", maps, report["fit_s"], len(the_rig.lights()), unique_fraction=report["unique_fraction"])

                dense = baselines.render_signals(truth, wi_dense, noise=noise, seed=seed)
                start = time.perf_counter()
                result = baselines.srm05_fit(dense, wi_dense[None].astype(np.float32), wo, truth.ior, seed=seed)
                seconds = time.perf_counter() - start
                add("SRM05 (dense)", baselines.as_maps(result, size, size, ior=truth.ior), seconds, len(wi_dense),
                    srm05_width=result["width"])
                del dense

                signal, geom = baselines.read_orbit(capture, sub)
                result = baselines.blackbox_fit(signal, geom.wi, geom.wo, truth.ior)
                add("black box", baselines.as_maps(result, 1, len(sub), ior=truth.ior), result["seconds"],
                    len(the_rig.lights()), fitted_pixels=len(sub), region_maps=_pixel_maps(truth, sub),
                    nfev_mean=float(result["nfev"].mean()))
    return {"size": size, "presets": list(presets), "noises": list(noises), "blackbox_pixels": int(blackbox_pixels),
            "seed": seed, "hist_edges": HIST_EDGES.tolist(), "rows": rows,
            "data": data_table(size)}


def data_table(size):
    """Capture images and raw data size (half-float RGB, uncompressed) per method."""
    per_image = HALF_RGB_BYTES * 1e6
    return {"orbit_images": 100, "dense_images": baselines.SRM05_LIGHTS,
            "orbit_bytes_per_megapixel": 100 * per_image,
            "dense_bytes_per_megapixel": baselines.SRM05_LIGHTS * per_image,
            "thesis_frame_megapixels": THESIS_IMAGE[0] * THESIS_IMAGE[1] / 1e6}


# --------------------------------------------------------------------------- rig design

def _perturbed(the_rig, error_m, seed):
    nominal = simulate.rig_lights(the_rig)
    if not error_m:
        return None, nominal
    rng = np.random.default_rng(seed + 31337)
    lights = copy.deepcopy(nominal)
    for light in lights:
        light.position_m = light.position_m + error_m * rng.standard_normal(3)
    return lights, nominal


RIG_SWEEPS = {
    "leds": [25, 50, 100, 200],
    "incidence_deg": [40, 50, 60, 70, 75],
    "noise": [0.0, 0.01, 0.02, 0.05],
    "led_position_error_mm": [0.0, 1.0, 2.0, 5.0],
    "rings": ["100 at 60", "50 at 60 + 50 at 40", "100 at 60 + 100 at 40"],
}
RING_LAYOUTS = {"100 at 60": [(100, 60)], "50 at 60 + 50 at 40": [(50, 60), (50, 40)],
                "100 at 60 + 100 at 40": [(100, 60), (100, 40)]}


def rig_study(size=40, presets=("oak", "tilted"), noise=0.02, seed=0, sweeps=None, log=print):
    """Accuracy of both of our methods against one rig setting at a time (others at the thesis rig:
    100 LEDs, one ring at 60 degrees, radius 0.25 m, 2% noise, exact LED positions)."""
    sweeps = sweeps or RIG_SWEEPS
    rows = []
    with tempfile.TemporaryDirectory(prefix="woodscan-rig-") as workdir:
        for preset in presets:
            truth = synth.synthesize(preset, seed, size, size)
            truth = simulate.shaded_truth(truth)                 # simulated flat: no normal map
            for variable, values in sweeps.items():
                for value in values:
                    leds, incidence, case_noise, error_mm, layout = 100, 60.0, noise, 0.0, [(100, 60)]
                    if variable == "leds":
                        layout = [(value, 60)]
                    elif variable == "incidence_deg":
                        layout = [(100, value)]
                    elif variable == "noise":
                        case_noise = value
                    elif variable == "led_position_error_mm":
                        error_mm = value
                    elif variable == "rings":
                        layout = RING_LAYOUTS[value]
                    rings = [rig.Ring(count=c, incidence_deg=i, phase_deg=1.8 * k) for k, (c, i) in enumerate(layout)]
                    the_rig = rig.Rig(rings=rings, width=size, height=size, seed=seed)
                    lights, nominal = _perturbed(the_rig, error_mm / 1000.0, seed)
                    folder = Path(workdir) / f"{preset}_{variable}_{value}".replace(" ", "_").replace("+", "")
                    capture = _simulate(truth, the_rig, case_noise, folder, lights, nominal)
                    for method, options in METHODS:
                        maps, report = pipeline.fit_capture(capture, None, options(), run=ONE_THREAD)
                        row = {"preset": preset, "variable": variable, "value": value, "method": method,
                               "lights": len(nominal), "seconds": report["timings"]["fit_s"]}
                        row.update(_scores(maps, truth))
                        del row["rerender_hist"]
                        rows.append(row)
                        log(f"# {preset:<7} {variable:<22} {str(value):<22} {method:<9} fiber "
                            f"{row['fiber_deg_median']:.3f}/{row['fiber_deg_p95']:.3f} deg, re-render median "
                            f"{100 * row['rerender_median']:.2f}%")
    return {"size": size, "presets": list(presets), "noise": noise, "seed": seed,
            "sweeps": {k: list(v) for k, v in sweeps.items()}, "rows": rows}


# --------------------------------------------------------------------------- clustering

CLUSTER_VARIANTS = {
    "clustered, 2 refine steps": cluster.ClusterOptions(refine_iterations=2),
    "clustered, no refine": cluster.ClusterOptions(refine_iterations=0),
    "clustered coarse (6 levels, 24 bins), 2 refine": cluster.ClusterOptions(bins=24, levels=6, refine_iterations=2),
}


def cluster_study(sizes=(64, 128), presets=("oak", "maple"), noises=(0.0, 0.02), seed=0, repeats=2, log=print):
    """Speed and accuracy of the clustered fit against the per-pixel fit (thesis+LM), same captures.
    Times are the best of ``repeats`` runs (the machine is shared)."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="woodscan-cluster-") as workdir:
        for size in sizes:
            for preset in presets:
                truth = synth.synthesize(preset, seed, size, size)
                truth = simulate.shaded_truth(truth)                 # simulated flat: no normal map
                for noise in noises:
                    capture = _simulate(truth, rig.Rig(width=size, height=size, seed=seed), noise,
                                        Path(workdir) / f"{preset}_{size}_{noise}")
                    case = {"size": size, "preset": preset, "noise": noise}
                    best = math.inf
                    for _ in range(repeats):
                        maps, report = pipeline.fit_capture(capture, None, fitting.FitOptions(), run=ONE_THREAD)
                        best = min(best, report["timings"]["fit_s"])
                    base = dict(case, method="per-pixel (thesis+LM)", seconds=best, unique_fraction=1.0)
                    base.update(_scores(maps, truth))
                    del base["rerender_hist"]
                    rows.append(base)
                    for name, options in CLUSTER_VARIANTS.items():
                        best = math.inf
                        for _ in range(repeats):
                            maps, report = cluster.fit_capture(capture, fitting.FitOptions(), options)
                            best = min(best, report["fit_s"])
                        row = dict(case, method=name, seconds=best, unique_fraction=report["unique_fraction"],
                                   speedup=base["seconds"] / best)
                        row.update(_scores(maps, truth))
                        del row["rerender_hist"]
                        rows.append(row)
                        log(f"# {size} {preset:<6} noise {noise:<4} {name:<48} unique {100 * row['unique_fraction']:.1f}%, "
                            f"x{row['speedup']:.2f}, fiber {row['fiber_deg_median']:.3f} deg (per-pixel "
                            f"{base['fiber_deg_median']:.3f}), re-render median {100 * row['rerender_median']:.2f}% "
                            f"({100 * base['rerender_median']:.2f}%)")
    return {"sizes": list(sizes), "presets": list(presets), "noises": list(noises), "seed": seed, "rows": rows}
