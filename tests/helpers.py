"""Shared helpers for the fitter tests: simulate a small capture and score a fit."""
import json
import shutil

from lab import evaluate
from fitter import fitting, formats, pipeline
from fitter.sim import rig, simulate, synth


def simulate_capture(folder, preset="oak", size=40, noise=0.02, seed=0, **rig_options):
    maps = synth.synthesize(preset, seed, size, size, rig_options.pop("pixel_pitch_m", 1e-5))
    the_rig = rig.Rig(width=size, height=size, pixel_pitch_m=maps.pixel_pitch_m, seed=seed, **rig_options)
    simulate.simulate(maps, the_rig, simulate.Noise(relative=noise, seed=seed), folder, dtype="float")
    return simulate.shaded_truth(maps)


def errors(fitted, truth):
    """Median/p95 errors over pixels that have a fiber highlight in the truth."""
    s = evaluate.score(fitted, truth)
    return {"fiber_median": s["fiber_deg_median"], "fiber_p95": s["fiber_deg_p95"],
            "width_median": s["width_rel_median"], "diffuse_median": s["diffuse_rel_median"],
            "fiber_color_median": s["fiber_color_rel_median"], "rerender_5": s["rerender_under_5pct"]}


def run_fit(folder, chunk_pixels=8192, **options):
    return pipeline.fit_capture(folder, None, fitting.FitOptions(**options),
                                run=pipeline.RunOptions(chunk_pixels=chunk_pixels))


def add_mask(folder, mask):
    """Give a capture folder a mask image (docs/spec.md section 3): fit only where mask != 0."""
    formats.write_image(folder / "mask.exr", mask, dtype="float")
    doc = formats.load_capture(folder)
    doc.mask = "mask.exr"
    formats.write_capture_json(doc, folder)


def edited_capture(tmp_path, capture, edit):
    """A copy of the capture (tmp_path/broken) with ``edit(folder, doc)`` applied to it and its
    capture.json. ``edit`` may return a string: the new capture.json text."""
    folder = tmp_path / "broken"
    shutil.copytree(capture, folder)
    doc = json.loads((folder / "capture.json").read_text())
    text = edit(folder, doc)
    (folder / "capture.json").write_text(text if isinstance(text, str) else json.dumps(doc))
    return folder
