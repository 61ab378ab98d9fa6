"""The maps writers refuse NaN and Inf (issue 14, section 3): a fit that produced a NaN (our
bug) stops with an error naming the map, and leaves no maps folder and no staging folder,
whether the maps are written whole (formats.write_maps) or streamed band by band
(formats.MapsWriter.write_rows, fit_capture(keep_maps=False))."""
import numpy as np
import pytest

from fitter import fitting, formats, pipeline
from fitter.sim import synth
from helpers import simulate_capture


def _leftovers(parent):
    return [p.name for p in parent.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("name", ["diffuse", "fiber_direction", "highlight_width"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_write_maps_refuses_nan_and_inf(tmp_path, name, bad):
    # Any valid maps do (these tests poison one value): the noise generator is the cheapest at 8 x 6.
    maps = synth.synthesize(synth.NOISE_PRESETS["oak"], 0, 8, 6)
    getattr(maps, name)[2, 3] = bad
    target = tmp_path / "maps"
    with pytest.raises(formats.FormatError) as info:
        formats.write_maps(maps, target)
    assert str(info.value) == f"{target}: refusing to write map {name!r} with NaN or Inf values"
    assert not target.exists() and not _leftovers(tmp_path)


def test_maps_writer_refuses_a_band_with_nan(tmp_path):
    maps = synth.synthesize(synth.NOISE_PRESETS["oak"], 0, 8, 6)
    band = {name: getattr(maps, name)[:3].copy() for name in formats.MAP_NAMES}
    band["fiber_color"][1, 1, 0] = np.nan
    writer = formats.MapsWriter(tmp_path, 8, 6)
    try:
        with pytest.raises(formats.FormatError, match="refusing to write map 'fiber_color' with NaN or Inf"):
            writer.write_rows(0, band)
    finally:
        writer.close()


@pytest.mark.parametrize("keep_maps", [True, False])
def test_a_fit_that_makes_nan_writes_nothing(tmp_path, monkeypatch, keep_maps):
    """fit_band made to return one NaN diffuse pixel: in memory (keep_maps) or streamed, the fit
    raises and the maps folder is not made."""
    simulate_capture(tmp_path / "cap", synth.NOISE_PRESETS["oak"], size=12, noise=0.0)
    real = fitting.fit_band

    def broken(*args, **kwargs):
        band = real(*args, **kwargs)
        band.diffuse[0, 1] = np.nan
        return band

    monkeypatch.setattr(fitting.band, "fit_band", broken)
    target = tmp_path / "maps"
    with pytest.raises(formats.FormatError, match="refusing to write map 'diffuse' with NaN or Inf"):
        pipeline.fit_capture(tmp_path / "cap", target, fitting.FitOptions(refine_iterations=1),
                             keep_maps=keep_maps, run=pipeline.RunOptions(processes=1))
    assert not target.exists() and not _leftovers(tmp_path)
