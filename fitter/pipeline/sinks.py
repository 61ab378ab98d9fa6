"""From fitted row bands to maps: whole images in memory, or a maps folder streamed band by band.

:class:`MemorySink` keeps every map whole (``fit_capture`` returns them);
:class:`StreamSink` writes each band to raw files in the staging folder as it
arrives (in any order: worker tiles finish out of order) and keeps only what
the finish needs of the whole image: the counts of each fit case, an evenly
strided sample of at most a quarter megapixel (report percentiles, preview
exposure) and block sums for the matte fill. Its finish then reads the raw
rows back band by band, fills the matte pixels, and writes the EXR maps and
PNG previews scanline by scanline, so its memory is that of a band, not of
the image. Both finishes use the same statistics and the same fill, so a maps
folder is the same either way (for images up to a quarter megapixel the
sample is every pixel).
"""
from __future__ import annotations

import concurrent.futures
import json
import math
import os

import numpy as np

from .. import formats, preview
from ..fitting.options import FIT_CASE_NAMES as CASE_NAMES, FIT_DIFFUSE
from ..fitting.matte import BlockSums, fill_unobserved


CHANNELS = {"diffuse": 3, "fiber_color": 3, "fiber_direction": 3, "highlight_width": 1, "fit_case": 1, "fit_error": 1,
            "dropped_samples": 1, "normal": 3}


EXTRA = (("fit_case", 1), ("fit_error", 1), ("dropped_samples", 1), ("normal", 3))


SAMPLE_PIXELS = 1 << 18


def empty_maps(height, width):
    """Zeroed fit outputs: name -> (height, width[, 3]) float32."""
    return {name: np.zeros((height, width, c) if c > 1 else (height, width), np.float32) for name, c in CHANNELS.items()}


class ReportStats:
    """Fit-case counts over every pixel and an evenly strided sample of at most
    SAMPLE_PIXELS pixels (every pixel of smaller images) of fit_error and fiber_color."""

    def __init__(self, height, width):
        self.step = max(1, math.ceil(math.sqrt(height * width / SAMPLE_PIXELS)))
        self.counts = np.zeros(len(CASE_NAMES), np.int64)
        self.steep = 0               # fibrous pixels fitted STEEP_WARN_DEG or more out of the plane
        self.samples = {}            # row -> (fit_error (w,), fiber_color (w, 3))

    def add(self, row_begin, maps):
        self.counts += np.bincount(maps["fit_case"].astype(np.int64).reshape(-1), minlength=len(CASE_NAMES))[:len(CASE_NAMES)]
        steep = np.abs(maps["fiber_direction"][..., 2]) >= math.sin(math.radians(STEEP_WARN_DEG))
        self.steep += int(np.count_nonzero(steep & (maps["fit_case"] != FIT_DIFFUSE)))
        first = -row_begin % self.step                  # the band's first row on the sample grid
        for i in range(first, len(maps["fit_case"]), self.step):
            self.samples[row_begin + i] = (maps["fit_error"][i, ::self.step].copy(),
                                           maps["fiber_color"][i, ::self.step].copy())

    def sample(self, index):
        rows = [self.samples[row][index] for row in sorted(self.samples)]
        return np.concatenate(rows) if rows else np.zeros((0,) if index == 0 else (0, 3), np.float32)

    def report(self):
        total = max(int(self.counts.sum()), 1)
        fit_error = self.sample(0)
        fibrous = max(int(self.counts.sum() - self.counts[FIT_DIFFUSE]), 1)
        return {"fit_cases": {name: float(self.counts[code] / total) for code, name in CASE_NAMES.items()},
                "steep_fibers": self.steep / fibrous,
                "fit_error_percentiles": {f"p{p}": float(np.percentile(fit_error, p)) for p in (50, 90, 95, 99)}}

    def fiber_peak(self):
        return preview.fiber_peak(self.sample(1))


NO_SIGNAL_WARN_SHARE = 0.5      # warn when more of the fitted pixels than this carry no signal


def signal_warnings(capture, stats):
    """report.json's warnings about the fit's input (one line each)."""
    fitted, dark = stats.get("fitted_pixels", 0), stats.get("no_signal_pixels", 0)
    if fitted and dark > NO_SIGNAL_WARN_SHARE * fitted:
        return [f"{capture.json_path}: {100.0 * dark / fitted:.1f}% of the fitted pixels carry no signal "
                f"(zero or negative in every photograph: all-zero colours); more than "
                f"{100 * NO_SIGNAL_WARN_SHARE:.0f}% usually means black, negative or wrongly exposed images"]
    return []


# Fibers this far out of the plane show one ring at 60 degrees only their lobe's tail: on simulated
# samples half of them re-render more than 5% off from other views (docs/capture.md, issue 14).
STEEP_WARN_DEG, STEEP_WARN_SHARE = 22.0, 0.05


def steep_warnings(capture, report):
    """report.json's warning when a one-ring capture has many fibers it cannot pin down."""
    share = report.get("steep_fibers", 0.0)
    if report["rings"] == 1 and share > STEEP_WARN_SHARE:
        return [f"{capture.json_path}: {100.0 * share:.1f}% of the fibrous pixels are fitted "
                f"{STEEP_WARN_DEG:.0f} degrees or more out of the plane, where one ring sees only the tail of the "
                f"highlight: their fiber axes are uncertain to about a degree, which shows from other views; a "
                f"second ring at 75-85 degrees pins them down (docs/capture.md)"]
    return []


def build_report(capture, stats, options, ring_count, report_stats):
    """report.json of a fit (docs/spec.md section 4): the capture, timings and fit statistics."""
    width, height = capture.width, capture.height
    timings = stats["timings"]
    report = {
        "capture": str(capture.folder), "width": width, "height": height, "lights": len(capture.lights),
        "rings": ring_count, "values": capture.values, "camera": capture.camera["type"],
        "calibration": {"brackets": any(light.exposures for light in capture.lights),
                        "white_reference": capture.white_reference is not None,
                        "color": sorted(capture.color) if capture.color else None,
                        "saturated_samples": stats["saturated_samples"]},
        "method": "thesis" if options.refine_iterations == 0 else "thesis+lm",
        "timings": {k: round(v, 4) for k, v in timings.items()},
        "pixels_per_second": round(width * height / max(timings["total_s"], 1e-9), 1),
        "irls_steps_mean": stats["irls_steps_sum"] / max(stats["pixels"], 1),
        "refine_iterations": options.refine_iterations,
        "refine_accepted_steps_mean": stats["refine_steps_sum"] / max(stats["pixels"], 1),
    }
    report.update(report_stats.report())
    report["model_selection"] = model_selection_report(capture, stats, options)
    report["robust"] = robust_report(capture, stats, options)
    report.update(stats.get("report_extra", {}))
    report["warnings"] = report.get("warnings", []) + signal_warnings(capture, stats) + steep_warnings(capture, report)
    return report


def model_selection_report(capture, stats, options):
    """report.json's ``model_selection``: how diffuse and fiber pixels were told apart (fitting/select.py)."""
    n = len(capture.lights)
    if not options.select_lobe:
        return {"test": "none", "rule": "a pixel is diffuse where the fitted fiber highlight adds < 5%"}
    samples = 3 * n
    return {"test": "BIC", "samples_per_pixel": samples,
            "rule": (f"the lobe is kept where N ln(rss_diffuse / rss_lobe) > {options.selection_penalty:g} * 6 ln N "
                     f"(N = {samples} samples, 6 extra unknowns: threshold {options.selection_penalty * 6 * math.log(samples):.1f}); "
                     "else the pixel is diffuse with k_f = 0 and no fiber axis"),
            "lobe_rejected_pixels": int(stats.get("lobe_rejected_pixels", 0)),
            "lobe_rejected_share": float(stats.get("lobe_rejected_pixels", 0) / max(stats.get("fitted_pixels", 0), 1))}


def robust_report(capture, stats, options):
    """report.json's ``robust``: the weights, the noise estimated from the data and what was dropped."""
    if options.robust_iterations <= 0:
        return {"weights": "none"}
    fitted = max(stats.get("fitted_pixels", 0), 1)
    return {"weights": ("Tukey biweight (c = 4.685) on residual / (expected noise x the pixel's robust spread)"
                        + (", times 1 / expected noise variance" if options.noise_weights else "")),
            "iterations": options.robust_iterations,
            "noise_model": "sigma^2 = a m^2 + b / cos(theta_i)^2, a and b from each pixel's residuals",
            "noise_relative_mean": stats.get("noise_relative_sum", 0.0) / fitted,
            "noise_read_mean": stats.get("noise_read_sum", 0.0) / fitted,
            "dropped_samples": int(stats.get("dropped_samples", 0)),
            "dropped_share": float(stats.get("dropped_samples", 0) / (fitted * len(capture.lights))),
            "pixels_with_dropped_share": float(stats.get("pixels_with_dropped", 0) / fitted),
            "map": "dropped_samples", **light_report(capture, stats)}


LIGHT_DROPPED_SHARE = 0.5      # a light whose samples were dropped in more than this share of the pixels


def light_report(capture, stats):
    """``lights_used`` and ``lights_dropped`` (indices into the capture's lights) and each light's
    share of dropped samples: a light dropped in most pixels (behind the relief, saturated, a
    wrong position or intensity) is named, so a person can check it."""
    per_light = np.asarray(stats.get("dropped_per_light", np.zeros(len(capture.lights))), np.float64)
    share = per_light / max(stats.get("fitted_pixels", 0), 1)
    dropped = [int(k) for k in np.flatnonzero(share > LIGHT_DROPPED_SHARE)]
    return {"lights_used": [k for k in range(len(capture.lights)) if k not in dropped], "lights_dropped": dropped,
            "light_dropped_share": [round(float(v), 4) for v in share]}


def _write_report(folder, report):
    path = folder / "report.json"
    try:
        path.write_text(json.dumps(report, indent=1) + "\n")
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise formats.FormatError(f"{path}: cannot write: {reason[:1].lower() + reason[1:]}") from None


def empty_stats():
    """Fit statistics to add tiles' stats to (:func:`add_stats`)."""
    return {"timings": {"read_s": 0.0, "fit_s": 0.0}, "pixels": 0, "irls_steps_sum": 0.0,
            "refine_steps_sum": 0.0, "saturated_samples": 0, "fitted_pixels": 0, "no_signal_pixels": 0,
            "lobe_rejected_pixels": 0, "dropped_samples": 0, "pixels_with_dropped": 0,
            "noise_relative_sum": 0.0, "noise_read_sum": 0.0}


def add_stats(total, part):
    """Add one tile's fit_rows stats; timings add up to CPU seconds over workers, not wall time."""
    for key in ("pixels", "irls_steps_sum", "refine_steps_sum", "saturated_samples", "fitted_pixels",
                "no_signal_pixels", "lobe_rejected_pixels", "dropped_samples", "pixels_with_dropped",
                "noise_relative_sum", "noise_read_sum"):
        total[key] += part.get(key, 0)
    for key, value in part["timings"].items():
        total["timings"][key] = total["timings"].get(key, 0.0) + value
    if "dropped_per_light" in part:
        total["dropped_per_light"] = total.get("dropped_per_light", 0) + np.asarray(part["dropped_per_light"])


def collect(capture, maps_dir, keep_maps, options, ring_count, run, force=False):
    """(WoodMaps or None, report) of a fit: ``run(sink)`` fits every row into the sink
    and returns the stats. Whole maps in memory (written to ``maps_dir`` if given),
    or with a ``maps_dir`` and ``keep_maps=False`` streamed there (None returned)."""
    if maps_dir is None or keep_maps:
        sink = MemorySink(capture.height, capture.width)
        return sink.finish(capture, run(sink), options, ring_count, maps_dir, force)
    with formats.atomic_folder(maps_dir, capture.input_paths(), force) as staging:
        sink = StreamSink(staging, capture.height, capture.width, options.fill_matte, options.fill_share)
        try:
            stats = run(sink)
        except BaseException:
            sink.close()
            raise
        return None, sink.finish(capture, stats, options, ring_count)


class MemorySink:
    """Bands of rows [row_begin, row_begin + height) stored into whole arrays (``maps``)."""

    def __init__(self, height, width, row_begin=0):
        self.maps, self.row_begin = empty_maps(height, width), row_begin

    def store(self, row_begin, maps):
        rows = slice(row_begin - self.row_begin, row_begin - self.row_begin + len(maps["fit_case"]))
        for name, array in maps.items():
            self.maps[name][rows] = array

    def finish(self, capture, stats, options, ring_count, maps_dir=None, force=False):
        """(WoodMaps, report) of a whole image; the maps folder is written if ``maps_dir``."""
        out = self.maps
        report_stats = ReportStats(capture.height, capture.width)
        report_stats.add(0, out)
        report = build_report(capture, stats, options, ring_count, report_stats)
        if options.fill_matte:
            fill_unobserved(out["fiber_direction"], out["highlight_width"], out["fit_case"] != FIT_DIFFUSE,
                            share=options.fill_share)
        maps = formats.WoodMaps(out["diffuse"], out["fiber_color"], out["fiber_direction"], out["highlight_width"],
                                capture.pixel_pitch_m, capture.ior,
                                extra={"fit_case": out["fit_case"], "fit_error": out["fit_error"],
                                       "dropped_samples": out["dropped_samples"], "normal": out["normal"]},
                                info={"fit_report": "report.json"})
        if maps_dir is not None:
            peak = report_stats.fiber_peak()     # as StreamSink does
            formats.write_maps(maps, maps_dir, previews=lambda m, f: preview.write_previews(m, f, peak),
                               extra_files={"report": lambda f: _write_report(f, report)},
                               inputs=capture.input_paths(), force=force)
        return maps, report


class StreamSink:
    """Bands written to raw per-map files in ``staging`` (a folder from formats.atomic_folder),
    in any order; :meth:`finish` turns them into the maps folder band by band."""

    def __init__(self, staging, height, width, fill=True, share=0.0):
        self.staging, self.height, self.width = staging, height, width
        self.raw = staging / ".raw"
        self.raw.mkdir()
        self.files = {name: os.open(self.raw / name, os.O_RDWR | os.O_CREAT, 0o600) for name in CHANNELS}
        self.report_stats = ReportStats(height, width)
        self.blocks = BlockSums(height, width, share=share) if fill else None

    def _row_bytes(self, name):
        return self.width * CHANNELS[name] * 4

    def store(self, row_begin, maps):
        for name, fd in self.files.items():
            data = memoryview(np.ascontiguousarray(maps[name], np.float32).tobytes())
            offset = row_begin * self._row_bytes(name)
            try:
                while data:                 # a write cut short (the disk filling) is followed by its error
                    written = os.pwrite(fd, data, offset)
                    data, offset = data[written:], offset + written
            except OSError as exc:
                reason = exc.strerror or str(exc)
                raise formats.FormatError(f"{self.raw / name}: cannot write fitted rows: "
                                          f"{reason[:1].lower() + reason[1:]}") from None
        self.report_stats.add(row_begin, maps)
        if self.blocks is not None:
            self.blocks.add(row_begin, maps["fiber_direction"], maps["highlight_width"], maps["fit_case"] != FIT_DIFFUSE)

    def read(self, row_begin, row_end):
        out = {}
        for name, fd in self.files.items():
            size = (row_end - row_begin) * self._row_bytes(name)
            raw = os.pread(fd, size, row_begin * self._row_bytes(name))
            if len(raw) != size:
                raise RuntimeError(f"{self.raw / name}: rows {row_begin}-{row_end} were never fitted")
            data = np.frombuffer(raw, np.float32)
            shape = (row_end - row_begin, self.width) + ((CHANNELS[name],) if CHANNELS[name] > 1 else ())
            out[name] = data.reshape(shape).copy()
        return out

    def close(self):
        """Close and remove the raw files (again: a no-op)."""
        for fd in self.files.values():
            os.close(fd)
        self.files = {}
        if self.raw.exists():
            for path in self.raw.iterdir():
                path.unlink()
            self.raw.rmdir()

    def finish(self, capture, stats, options, ring_count, band_pixels=1 << 16):
        """Write the maps folder's files into the staging folder; returns the report."""
        report = build_report(capture, stats, options, ring_count, self.report_stats)
        try:
            maps = formats.MapsWriter(self.staging, self.width, self.height, EXTRA, capture.pixel_pitch_m, capture.ior)
        except BaseException:
            self.close()
            raise
        previews = None
        # PNG encoding releases the GIL: a thread writes each band's previews while
        # this one writes its EXR maps (at most one band ahead).
        pool = concurrent.futures.ThreadPoolExecutor(1)
        pending = None
        try:
            previews = preview.PreviewWriter(self.staging / "preview", self.width, self.height,
                                             self.report_stats.fiber_peak())
            rows = max(1, band_pixels // self.width)
            for row_begin in range(0, self.height, rows):
                row_end = min(self.height, row_begin + rows)
                band = self.read(row_begin, row_end)
                if self.blocks is not None:
                    self.blocks.apply(row_begin, band["fiber_direction"], band["highlight_width"],
                                      band["fit_case"] != FIT_DIFFUSE)
                maps.write_rows(row_begin, band)        # checks for NaN/Inf first
                if pending is not None:
                    pending.result()
                pending = pool.submit(previews.write_rows, row_begin, band)
            if pending is not None:
                pending.result()
            pool.shutdown(wait=True)
            maps.close()
            previews.close()
        except BaseException:
            # The first error is the one told: every other file is let go quietly (one
            # that failed is never written again: OpenEXR would wait forever).
            pool.shutdown(wait=True, cancel_futures=True)
            for writer in list(maps.writers.values()) + (list(previews.writers.values()) if previews else []):
                writer.discard()
            raise
        finally:
            self.close()
        maps.finish({"fit_report": "report.json"})
        _write_report(self.staging, report)
        return report
