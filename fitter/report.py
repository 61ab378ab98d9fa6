"""``python -m fitter report MAPS``: the HTML report of one fit (matplotlib, Agg): the maps, histograms of
the parameters and of the fit error, the scan viewer (:mod:`fitter.viewer`), and the worst-fitted pixels
with their orbit signal and fitted curve (the latter needs the capture: ``--capture`` or the
``capture`` that the fit's report.json records). The page helpers are shared with the benchmark
report in ``lab/bench_report.py``.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from . import fitting, formats, model, preview
from .pipeline import read_orbit


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.rcParams.update({"font.size": 8, "figure.dpi": 80, "axes.grid": True, "grid.alpha": 0.3})
    return plt


def _save(fig, folder, name):
    path = Path(folder) / name
    fig.savefig(path, dpi=80, bbox_inches="tight")
    fig.clf()
    import matplotlib.pyplot as plt
    plt.close(fig)
    return name


def _table(header, rows):
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _page(title, sections):
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;font-size:14px}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:2px 6px;"
             "text-align:right}th{background:#eee}img{max-width:100%}code{background:#f4f4f4}")
    return (f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{style}</style></head><body><h1>{html.escape(title)}</h1>\n" + "\n".join(sections) +
            "\n</body></html>\n")


def _img(name, caption):
    return f"<figure><img src='{name}' alt='{html.escape(caption)}'><figcaption>{html.escape(caption)}</figcaption></figure>"


def _median(rows, key):
    values = [r[key] for r in rows if r.get(key) is not None]
    return float(np.median(values)) if values else float("nan")


def _pct(x, digits=2):
    return f"{100 * x:.{digits}f}%"


VIEWER_BEGIN, VIEWER_END = "<!-- woodscan viewer -->", "<!-- /woodscan viewer -->"


def viewer_section(maps_dir, out_dir, name="viewer", maps=None, capture_dir=None, heading="Relight the scan"):
    """Write the viewer page of ``maps_dir`` (fitter/viewer.py) to ``out_dir/name``; return the
    HTML section that embeds it (an iframe, so the page works from file:// as on its own)."""
    from . import viewer
    viewer.write_page(maps_dir, Path(out_dir) / name, maps=maps, capture_dir=capture_dir)
    return (f"{VIEWER_BEGIN}<h2>{html.escape(heading)}</h2><p>The fitted maps relit in WebGL2 with the model of "
            f"docs/spec.md section 2: drag on the image to move the light; LED ring, exposure, tilt, terms and overlays "
            f"on the right (<a href='{name}/index.html'>on its own page</a>; docs/viewer.md).</p>"
            f"<iframe src='{name}/index.html' title='scan viewer' style='width:100%;height:640px;border:0'>"
            f"</iframe>{VIEWER_END}")


def embed_viewer(page, maps_dir, name="scan", heading="A scan in the viewer", capture_dir=None):
    """Add the scan viewer of ``maps_dir`` to an existing report page (before ``</body>``, or in place
    of the viewer section it has already); writes the viewer to ``name/`` beside the page."""
    page = Path(page)
    text = page.read_text()
    section = viewer_section(maps_dir, page.parent, name, capture_dir=capture_dir, heading=heading)
    if VIEWER_BEGIN in text and VIEWER_END in text:
        head, rest = text.split(VIEWER_BEGIN, 1)
        text = head + section + rest.split(VIEWER_END, 1)[1]
    elif "</body>" in text:
        text = text.replace("</body>", section + "\n</body>", 1)
    else:
        raise formats.FormatError(f"{page}: no </body> to put the viewer before")
    page.write_text(text)
    return page


def _capture_for(maps_dir, capture_dir):
    if capture_dir:
        return Path(capture_dir)
    report = Path(maps_dir) / "report.json"
    if Path(maps_dir).suffix == ".json":          # MAPS_DIR given as its maps.json
        report = Path(maps_dir).parent / "report.json"
    if report.is_file():
        doc = formats.read_json(report)
        if not isinstance(doc, dict):
            raise formats.FormatError(f"{report}: expected a JSON object (a fit's report), got a {type(doc).__name__}")
        recorded = doc.get("capture")
        if recorded is not None and not isinstance(recorded, str):
            raise formats.FormatError(f"{report}: 'capture' must be the capture folder's path, got {recorded!r:.60}")
        if recorded and (Path(recorded) / "capture.json").is_file():
            return Path(recorded)
    return None


def _histogram(ax, values, bins=50):
    """A histogram of the finite values, also when they are all (nearly) one huge number:
    NumPy's own range padding (+-0.5) vanishes at 1e30 and its bins then fail."""
    values = np.asarray(values, np.float64).reshape(-1)
    values = values[np.isfinite(values)]
    if not values.size:
        ax.text(0.5, 0.5, "no finite values", ha="center", va="center", transform=ax.transAxes)
        return
    low, high = float(values.min()), float(values.max())
    if high - low <= 1e-6 * max(abs(low), abs(high), 1e-300):
        pad = max(1e-3 * max(abs(low), abs(high)), 0.5 if max(abs(low), abs(high)) < 1e3 else 0.0)
        low, high = low - pad, high + pad
    ax.hist(values, bins=bins, range=(low, high), color="tab:blue")


def worst_pixels(fit_error, count=6):
    """Flat indices of the ``count`` largest finite fit errors, worst first."""
    error = np.where(np.isfinite(fit_error), fit_error, -np.inf).reshape(-1)
    count = min(count, error.size)
    top = np.argpartition(-error, count - 1)[:count]
    return top[np.argsort(-error[top])]


def maps_report(maps_dir, out_dir, capture_dir=None, worst=6, log=lambda text: None, force=False):
    """Write index.html with the maps, parameter and residual histograms and the worst pixels,
    to ``out_dir`` atomically (the rules of :func:`formats.atomic_folder`); returns the page path."""
    plt = _pyplot()
    maps = formats.load_maps(maps_dir)
    target = Path(out_dir)
    capture_path = _capture_for(maps_dir, capture_dir)
    with formats.atomic_folder(target, [maps_dir, capture_path], force) as out_dir:
        _maps_page(maps, maps_dir, out_dir, capture_path, worst, plt)
    return target / "index.html"


def _decisions(maps_dir):
    """How the fit told diffuse from fibrous pixels and which samples it dropped (report.json's
    ``model_selection`` and ``robust``, issue 17), as paragraphs; none without a report."""
    path = Path(maps_dir) / "report.json"
    try:
        report = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    out = []
    selection = report.get("model_selection")
    if selection:
        share = selection.get("lobe_rejected_share")
        out.append(f"<p>Model selection: {html.escape(selection.get('test', ''))}: "
                   f"{html.escape(selection.get('rule', ''))}"
                   + (f"; lobes rejected in {100 * share:.1f}% of the pixels" if share is not None else "") + ".</p>")
    robust = report.get("robust")
    if robust and robust.get("weights") != "none":
        out.append(f"<p>Weights: {html.escape(robust['weights'])}; noise {html.escape(robust['noise_model'])} "
                   f"(mean relative {robust['noise_relative_mean']:.4f}); {100 * robust['dropped_share']:.2f}% of the "
                   f"samples dropped, in {100 * robust['pixels_with_dropped_share']:.1f}% of the pixels "
                   f"(map <code>dropped_samples</code>); lights dropped (zero weight in over half the pixels): "
                   f"{', '.join(str(k) for k in robust.get('lights_dropped', [])) or 'none'}.</p>")
    return out


def _maps_page(maps, maps_dir, out_dir, capture_path, worst, plt):
    sections = [f"<p>Maps <code>{html.escape(str(maps_dir))}</code>: {maps.width} x {maps.height}, pitch "
                f"{maps.pixel_pitch_m * 1e6:.2f} um, ior {maps.ior}.</p>"]
    fit_error = maps.extra.get("fit_error")
    fit_case = maps.extra.get("fit_case")
    sections.append(viewer_section(maps_dir, out_dir, "viewer", maps=maps, capture_dir=capture_path))

    panels = [("diffuse", preview.linear_to_srgb8(maps.diffuse)),
              ("fiber colour", preview.linear_to_srgb8(maps.fiber_color, 0.9 / (float(np.quantile(maps.fiber_color, 0.99)) or 1.0))),
              ("fiber direction", preview.fiber_wheel(maps.fiber_direction)),
              ("highlight width (0-0.35 rad)", preview.false_colour(maps.highlight_width, 0.0, 0.35))]
    if fit_error is not None:
        panels.append(("fit error (0-p99)", preview.false_colour(fit_error, 0.0, float(np.quantile(fit_error, 0.99)) or 1.0)))
    if fit_case is not None:
        panels.append(("fit case: diffuse / one / two lobes", preview.false_colour(fit_case, 0.0, 2.0)))
    dropped = maps.extra.get("dropped_samples")
    if dropped is not None:
        panels.append(("dropped samples (0-p99)", preview.false_colour(dropped, 0.0, float(np.quantile(dropped, 0.99)) or 1.0)))
    fig, axes = plt.subplots(1, len(panels), figsize=(2.6 * len(panels), 2.8))
    for ax, (title, image) in zip(np.atleast_1d(axes), panels):
        ax.imshow(image, interpolation="nearest")
        ax.set_title(title)
        ax.axis("off")
    sections.append(_img(_save(fig, out_dir, "maps.png"), "The fitted maps."))

    u = maps.fiber_direction
    elevation = np.degrees(np.arcsin(np.clip(u[..., 2], -1, 1)))
    azimuth = np.degrees(np.arctan2(u[..., 1], u[..., 0]) % np.pi)
    hists = [("fiber azimuth, deg (mod 180)", azimuth), ("fiber elevation, deg", elevation),
             ("highlight width, rad", maps.highlight_width), ("k_d (mean RGB)", maps.diffuse.mean(-1)),
             ("k_f (mean RGB)", maps.fiber_color.mean(-1))]
    if fit_error is not None:
        hists.append(("fit error (relative RMS)", fit_error))
    fig, axes = plt.subplots(1, len(hists), figsize=(2.6 * len(hists), 2.3))
    for ax, (title, values) in zip(axes, hists):
        _histogram(ax, values)
        ax.set_title(title)
    sections.append(_img(_save(fig, out_dir, "histograms.png"), "Histograms of the parameters and of the fit error."))

    rows = [["diffuse", f"{np.median(maps.diffuse.mean(-1)):.3f}", f"{np.percentile(maps.diffuse.mean(-1), 95):.3f}"],
            ["fiber colour", f"{np.median(maps.fiber_color.mean(-1)):.3f}", f"{np.percentile(maps.fiber_color.mean(-1), 95):.3f}"],
            ["highlight width, rad", f"{np.median(maps.highlight_width):.3f}", f"{np.percentile(maps.highlight_width, 95):.3f}"],
            ["fiber elevation, deg", f"{np.median(elevation):.1f}", f"{np.percentile(elevation, 95):.1f}"]]
    if fit_error is not None:
        rows.append(["fit error", _pct(float(np.median(fit_error))), _pct(float(np.percentile(fit_error, 95)))])
    if fit_case is not None:
        rows += [[f"fit case {name}", _pct(float(np.mean(fit_case == code)), 1), ""] for code, name in fitting.FIT_CASE_NAMES.items()]
    if dropped is not None:
        rows.append(["dropped samples per pixel (robust weights)", f"{np.median(dropped):.0f}", f"{np.percentile(dropped, 95):.0f}"])
    sections.append(_table(["", "median", "p95"], rows))
    sections += _decisions(maps_dir)

    if fit_error is None:
        sections.append("<p>No fit_error map in this maps folder: no worst pixels.</p>")
    elif capture_path is None:
        sections.append("<p>Worst pixels need the capture: pass <code>--capture CAPTURE_DIR</code>.</p>")
    else:
        sections += _worst_section(maps, capture_path, worst_pixels(fit_error, worst), out_dir, plt)
    (out_dir / "index.html").write_text(_page(f"Woodscan fit report: {Path(maps_dir).name}", sections))


def _worst_section(maps, capture_path, pixels, out_dir, plt):
    capture = formats.load_capture(capture_path)
    if (capture.width, capture.height) != (maps.width, maps.height):
        return [f"<p>Capture {html.escape(str(capture_path))} is {capture.width} x {capture.height}, the maps "
                f"{maps.width} x {maps.height}: no worst pixels.</p>"]
    signal, geom = read_orbit(capture, pixels)
    flat = lambda a: a.reshape((-1,) + a.shape[2:])[pixels]  # noqa: E731
    wi = geom.wi if geom.wi.shape[0] == len(pixels) else np.broadcast_to(geom.wi, (len(pixels),) + geom.wi.shape[1:])
    wo = geom.wo if geom.wo.shape[0] == len(pixels) else np.broadcast_to(geom.wo, (len(pixels), 3))
    fitted = model.wood_brdf(wi, wo[:, None], flat(maps.diffuse)[:, None], flat(maps.fiber_color)[:, None],
                             flat(maps.fiber_direction)[:, None], flat(maps.highlight_width)[:, None], maps.ior)
    fig, axes = plt.subplots(1, len(pixels), figsize=(2.8 * len(pixels), 2.5), squeeze=False)
    error = maps.extra["fit_error"].reshape(-1)
    rows = []
    for k, (ax, p) in enumerate(zip(axes[0], pixels)):
        row, col = divmod(int(p), maps.width)
        for c, colour in enumerate(("tab:red", "tab:green", "tab:blue")):
            ax.plot(signal[k, :, c], ".", color=colour, ms=2)
            ax.plot(fitted[k, :, c], "-", color=colour, lw=0.8)
        ax.set_title(f"({col}, {row}) error {_pct(float(error[p]), 1)}")
        ax.set_xlabel("light index")
        u = maps.fiber_direction[row, col]
        rows.append([f"({col}, {row})", _pct(float(error[p]), 1),
                     f"{np.degrees(np.arctan2(u[1], u[0]) % np.pi):.1f}", f"{np.degrees(np.arcsin(u[2])):.1f}",
                     f"{maps.highlight_width[row, col]:.3f}"])
    axes[0, 0].set_ylabel("BRDF (dots: capture, lines: fit)")
    return ["<h2>Worst-fitted pixels</h2>",
            _img(_save(fig, out_dir, "worst_pixels.png"), f"Orbit signal (dots) and the fitted model (lines) of the "
                 f"pixels with the largest fit error; capture {capture_path}."),
            _table(["pixel (col, row)", "fit error", "azimuth, deg", "elevation, deg", "width, rad"], rows)]
