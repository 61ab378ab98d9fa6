"""The node group's cost to first render, in Cycles and in EEVEE (whose first render compiles its shader).

Renders a 16 x 16 flat sample (a 16 x 16 synthetic scan) with the node group "Woodscan Wood BSDF",
twice per engine, each time in a fresh file. The first render includes the shader's compile
(EEVEE: GLSL; Cycles: SVM); the second, with another light, shows the cost once this process has
compiled that shader before. Prints the seconds of each render and the image means.

Run:  .venv/bin/python tests/bench/eevee_compile.py
      MESA_SHADER_CACHE_DISABLE=true .venv/bin/python tests/bench/eevee_compile.py   # software OpenGL: a cold compile
Last line of output: one JSON object.
"""
from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import bpy_support  # noqa: E402,F401 - before bpy (the OSL recipe)
import bpy  # noqa: E402
import numpy as np  # noqa: E402

from lab import blender_scene as wscene  # noqa: E402
from shaders import materials  # noqa: E402

LIGHTS = ((0.1, 0.0, 0.06), (-0.08, 0.05, 0.1))


def main():
    result = {}
    with tempfile.TemporaryDirectory(prefix="woodscan-eevee-") as tmp:
        maps = wscene.small_scan(Path(tmp) / "maps")
        for engine in ("CYCLES", wscene.eevee_engine()):
            runs = []
            for position in LIGHTS:
                scene = bpy_support.clean_file()
                wscene.setup_render(scene, 16, 16, engine=engine)
                material = materials.make_material(maps, "node_group", normal_map=False)
                wscene.lit_sample(material, 0.016, position)
                started = time.time()
                image = np.asarray(wscene.render_array(scene, Path(tmp)))
                runs.append({"seconds": round(time.time() - started, 2), "mean": round(float(image.mean()), 5)})
                print(f"{engine} light {position}: {runs[-1]['seconds']} s, mean {runs[-1]['mean']}", flush=True)
            result[engine] = runs
    print(json.dumps(result))


if __name__ == "__main__":
    main()
