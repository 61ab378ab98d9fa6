"""Fits in worker processes (fitter.pipeline.workers): the same maps as one process, errors
and cancellation from inside a worker, and when the fitter chooses processes."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fitter import fitting, formats, pipeline
from fitter.pipeline import workers as parallel
from fitter.sim import rig, simulate, synth
from fitter.progress import Cancelled
from helpers import add_mask, simulate_capture

ROOT = Path(__file__).resolve().parents[1]
OPTIONS = dict(chunk_pixels=96)           # 4-row bands of a 24-pixel-wide capture: 6 bands, 6 tiles


def copy_capture(capture, folder):
    """A copy of a capture folder's files to break, and its capture.json document."""
    folder.mkdir()
    for path in capture.iterdir():
        if path.is_file():
            (folder / path.name).write_bytes(path.read_bytes())
    return folder, json.loads((folder / "capture.json").read_text())


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    folder = tmp_path_factory.mktemp("parallel") / "cap"
    simulate_capture(folder, "maple", size=24)
    return folder


def test_processes_give_the_one_process_maps(capture, tmp_path):
    pipeline.fit_capture(capture, tmp_path / "single", fitting.thesis_options(), run=pipeline.RunOptions(processes=1, **OPTIONS))
    single = formats.load_maps(tmp_path / "single")             # both through the same EXR writer
    # Through the command line: `python -m fitter` has no __main__ guard, which the
    # spawned workers must not re-run (fitter.pipeline.workers hides it while they start).
    proc = subprocess.run([sys.executable, "-m", "fitter", "fit", str(capture), "-o", str(tmp_path / "maps"),
                           "--fast", "--processes", "2", "--chunk-pixels", "96", "--backend", "numpy", "-q"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    maps = formats.load_maps(tmp_path / "maps")
    for name in formats.MAP_NAMES:
        np.testing.assert_array_equal(getattr(maps, name), getattr(single, name))
    report = json.loads((tmp_path / "maps" / "report.json").read_text())
    assert report["parallel"]["processes"] == 2 and report["parallel"]["tiles"] == 6
    assert report["parallel"]["worker_peak_rss_mb_max"] > 0


def test_worker_error_names_the_file_and_writes_nothing(capture, tmp_path):
    broken, doc = copy_capture(capture, tmp_path / "broken")
    (broken / doc["lights"][3]["file"]).write_bytes(b"not an exr" * 20)
    with pytest.raises(formats.FormatError, match=r"orbit_003\.exr: cannot read image"):
        pipeline.fit_capture(broken, tmp_path / "maps", fitting.thesis_options(), run=pipeline.RunOptions(processes=2, **OPTIONS))
    assert not (tmp_path / "maps").exists()


def test_cancelling_stops_the_workers_and_writes_nothing(capture, tmp_path):
    calls = []

    def progress(done, total, label=None):
        calls.append(done)
        raise Cancelled("stop")

    with pytest.raises(Cancelled):
        pipeline.fit_capture(capture, tmp_path / "maps", fitting.thesis_options(), run=pipeline.RunOptions(processes=2, **OPTIONS), progress=progress)
    assert calls and not (tmp_path / "maps").exists()


def test_worker_count_rules(capture, monkeypatch):
    loaded = formats.load_capture(capture)
    monkeypatch.delitem(sys.modules, "bpy", raising=False)                     # other tests may import it
    assert parallel.worker_count(loaded, pipeline.RunOptions(processes=3)) == 3
    assert parallel.worker_count(loaded, pipeline.RunOptions()) == 1                 # 24 x 24: below a quarter megapixel
    loaded.width = loaded.height = 1024
    monkeypatch.setattr(parallel.os, "cpu_count", lambda: 2)
    assert parallel.worker_count(loaded, pipeline.RunOptions()) == 2
    monkeypatch.setitem(sys.modules, "bpy", object())                             # inside Blender: threads
    assert parallel.worker_count(loaded, pipeline.RunOptions()) == 1


def test_streamed_folder_equals_the_in_memory_one(tmp_path):
    """fit_capture(keep_maps=False) streams bands to disk (fitter.pipeline.sinks.StreamSink), here
    from worker tiles that finish in any order; the folder matches the in-memory fit's:
    maps, matte fill, previews and report statistics."""
    simulate_capture(tmp_path / "cap", "oak", size=40)                # oak has matte patches
    options = dict(chunk_pixels=160)                                    # 4-row bands, 10 of them
    memory, memory_report = pipeline.fit_capture(tmp_path / "cap", tmp_path / "memory", fitting.FitOptions(), run=pipeline.RunOptions(processes=1, **options))
    none, report = pipeline.fit_capture(tmp_path / "cap", tmp_path / "streamed", fitting.FitOptions(), run=pipeline.RunOptions(processes=2, **options),
                                   keep_maps=False)
    assert none is None and (memory.extra["fit_case"] == fitting.FIT_DIFFUSE).any()
    streamed = formats.load_maps(tmp_path / "streamed")
    written = formats.load_maps(tmp_path / "memory")
    for name in formats.MAP_NAMES:
        np.testing.assert_array_equal(getattr(streamed, name), getattr(written, name))
    for name in ("fit_case", "fit_error"):
        np.testing.assert_array_equal(formats.read_image(tmp_path / "streamed" / f"{name}.exr", (("Y",),)),
                                      formats.read_image(tmp_path / "memory" / f"{name}.exr", (("Y",),)))
    for png in ("diffuse", "fiber_color", "fiber_direction", "highlight_width"):
        np.testing.assert_array_equal(formats.read_image(tmp_path / "streamed" / "preview" / f"{png}.png"),
                                      formats.read_image(tmp_path / "memory" / "preview" / f"{png}.png"))
    assert report["fit_cases"] == memory_report["fit_cases"]
    assert report["fit_error_percentiles"] == memory_report["fit_error_percentiles"]
    assert sorted(p.name for p in (tmp_path / "streamed").iterdir()) == sorted(p.name for p in (tmp_path / "memory").iterdir())


def test_fill_block_sums_do_not_depend_on_band_order_or_size():
    """The matte fill's block sums (fitter.fitting.matte.BlockSums) with blocks of several rows and
    columns, from bands that split blocks and arrive in any order, equal per-block sums."""
    from fitter.fitting import matte
    rng = np.random.default_rng(3)
    height, width = 23, 17
    u = rng.normal(size=(height, width, 3)).astype(np.float32)
    width_map = rng.uniform(0.05, 0.4, (height, width)).astype(np.float32)
    observed = rng.random((height, width)) < 0.7
    blocks = matte.BlockSums(height, width, work_pixels=44)               # 3 x 3 pixel blocks
    assert blocks.stride == 3                                              # 5-row bands split blocks
    starts = list(range(0, height, 5))
    for begin in rng.permutation(starts):              # (the stitched maps arrive in any order)
        end = min(height, begin + 5)
        blocks.add(int(begin), u[begin:end], width_map[begin:end], observed[begin:end])
    for by in range(blocks.sums.shape[0]):
        for bx in range(blocks.sums.shape[1]):
            cell = (slice(3 * by, 3 * by + 3), slice(3 * bx, 3 * bx + 3))
            seen = observed[cell]
            uu = u[cell].astype(np.float64)[seen]
            expected = [(uu[:, i] * uu[:, j]).sum() for i, j in matte._PAIRS]
            expected += [np.log(width_map[cell].astype(np.float64)[seen]).sum(), seen.sum(), seen.size]
            np.testing.assert_allclose(blocks.sums[by, bx], expected, rtol=1e-6, atol=1e-9)   # (logs in float32)


def test_streamed_fit_with_bad_input_leaves_nothing(capture, tmp_path):
    broken, doc = copy_capture(capture, tmp_path / "broken")
    formats.write_image(broken / doc["lights"][7]["file"], np.full((24, 24, 3), np.nan, np.float32), dtype="float")
    with pytest.raises(formats.FormatError, match=r"orbit_007\.exr: contains NaN"):
        pipeline.fit_capture(broken, tmp_path / "maps", fitting.thesis_options(), run=pipeline.RunOptions(processes=1, **OPTIONS), keep_maps=False)
    assert not list(tmp_path.glob("*maps*")) and not list(tmp_path.glob(".maps*"))


def test_bracketed_png_capture_in_processes(tmp_path):
    """PNG rows decode only onwards: each worker keeps its readers open and takes its
    tiles in increasing rows, skipping the other's; the maps equal one process's."""
    truth = synth.synthesize("walnut", 0, 24, 24, 1e-5)
    simulate.simulate(truth, rig.Rig(width=24, height=24, pixel_pitch_m=1e-5, seed=0),
                      simulate.Noise(relative=0.02), tmp_path / "cap",
                      photography=simulate.Photography(brackets=2, white_albedo=(0.8, 0.8, 0.8)))
    assert formats.load_capture(tmp_path / "cap").lights[0].exposures
    pipeline.fit_capture(tmp_path / "cap", tmp_path / "one", fitting.thesis_options(), run=pipeline.RunOptions(processes=1, **OPTIONS))
    _, report = pipeline.fit_capture(tmp_path / "cap", tmp_path / "two", fitting.thesis_options(), run=pipeline.RunOptions(processes=2, **OPTIONS),
                                keep_maps=False)
    assert report["parallel"]["tiles"] == 6
    one, two = formats.load_maps(tmp_path / "one"), formats.load_maps(tmp_path / "two")
    for name in formats.MAP_NAMES:
        np.testing.assert_array_equal(getattr(two, name), getattr(one, name))


def test_masked_capture_in_processes(tmp_path):
    simulate_capture(tmp_path / "cap", "oak", size=24)
    mask = np.zeros((24, 24), np.float32)
    mask[3:20, 5:22] = 1
    add_mask(tmp_path / "cap", mask)
    pipeline.fit_capture(tmp_path / "cap", tmp_path / "one", fitting.thesis_options(), run=pipeline.RunOptions(processes=1, **OPTIONS))
    pipeline.fit_capture(tmp_path / "cap", tmp_path / "two", fitting.thesis_options(), run=pipeline.RunOptions(processes=2, **OPTIONS), keep_maps=False)
    two = formats.load_maps(tmp_path / "two")
    written = formats.load_maps(tmp_path / "one")
    for name in formats.MAP_NAMES:
        np.testing.assert_array_equal(getattr(two, name), getattr(written, name))
    assert np.all(two.diffuse[mask == 0] == 0) and np.all(two.diffuse[mask > 0].max(-1) > 0)
