"""Peak SVM stack use of a Woodscan material in Cycles (its limit: 255 floats).

Cycles' SVM keeps every live value of a shader on a stack of 255 floats; a
material that needs more renders black, with one line in the log ("out of
SVM stack space, shader ... too big"). Cycles does not report the peak, so
this measures it: it adds K ballast floats that stay live while the whole
material is evaluated (a Mix Shader whose two branches both use them; Cycles
computes a mix's shared inputs before either branch) and finds the largest K
that still compiles. Peak use = 255 - K (a float or so high where a vector
finds no three free slots in a row).

Each try is one small render in a child process (a few seconds each, about
8 tries).

Run:  .venv/bin/python tests/bench/svm_stack.py [--variant node_group] [--derepeat] [--normal-map]
Last line of output: one JSON object.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

LIMIT = 255
FAILED = "out of SVM stack space"


def _child(ballast, variant, derepeat, normal_map, work):
    """Render a 2 x 2 flat sample with the material and ``ballast`` extra live floats (child process)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import bpy_support  # noqa: F401 - before bpy (the OSL recipe)
    import bpy

    from lab import blender_scene as wscene
    from shaders import materials

    maps = wscene.small_scan(Path(work) / "maps")
    bpy_support.clean_file()
    scene = bpy.context.scene
    wscene.setup_render(scene, 2, 2)
    material = materials.make_material(maps, variant, normal_map=normal_map, derepeat=derepeat,
                                       metres_per_uv=0.016 if derepeat else None)
    tree = material.node_tree
    output = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial" and n.target in ("CYCLES", "ALL"))
    wood = output.inputs["Surface"].links[0].from_socket
    if ballast:
        def math(op, a, b):
            node = tree.nodes.new("ShaderNodeMath")
            node.operation = op
            for socket, value in zip(node.inputs, (a, b)):
                if isinstance(value, bpy.types.NodeSocket):
                    tree.links.new(value, socket)
                else:
                    socket.default_value = value
            return node.outputs[0]

        position = tree.nodes.new("ShaderNodeSeparateXYZ")
        tree.links.new(tree.nodes.new("ShaderNodeNewGeometry").outputs["Position"], position.inputs[0])
        floats = [math("ADD", position.outputs[0], 1.0 + i) for i in range(ballast)]   # distinct: not merged

        def emission(values):
            total = values[0]
            for value in values[1:]:
                total = math("ADD", total, value)
            node = tree.nodes.new("ShaderNodeEmission")
            tree.links.new(math("MULTIPLY", total, 1e-30), node.inputs["Strength"])
            return node.outputs[0]

        inner = tree.nodes.new("ShaderNodeAddShader")
        tree.links.new(wood, inner.inputs[0])
        tree.links.new(emission(floats), inner.inputs[1])
        top = tree.nodes.new("ShaderNodeMixShader")      # fac: a zero Cycles cannot fold
        tree.links.new(math("MINIMUM", math("MAXIMUM", position.outputs[1], 0.0), 0.0), top.inputs["Fac"])
        tree.links.new(inner.outputs[0], top.inputs[1])
        tree.links.new(emission(floats[::-1]), top.inputs[2])
        tree.links.new(top.outputs[0], output.inputs["Surface"])
    wscene.lit_sample(material, 0.016, (0.1, 0.0, 0.1))
    wscene.render_array(scene, Path(work))


def fits(ballast, args, work):
    command = [sys.executable, __file__, "--child", str(ballast), "--variant", args.variant, "--work", work]
    command += ["--derepeat"] * args.derepeat + ["--normal-map"] * args.normal_map
    run = subprocess.run(command, capture_output=True, text=True)
    failed = FAILED in run.stdout + run.stderr
    if run.returncode and not failed:
        sys.stderr.write(run.stderr[-3000:])
        raise SystemExit(f"the render with {ballast} ballast floats failed (exit {run.returncode})")
    return not failed


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", default="node_group", choices=("node_group", "osl", "probe"))
    parser.add_argument("--derepeat", action="store_true", help="random-offset patches (three BSDFs)")
    parser.add_argument("--normal-map", action="store_true", help="a normal map (flat here) as the shading normal")
    parser.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--work", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child is not None:
        _child(args.child, args.variant, args.derepeat, args.normal_map, args.work)
        return
    with tempfile.TemporaryDirectory(prefix="woodscan-stack-") as work:
        if not fits(0, args, work):
            result = {"peak_stack_floats": None, "fits": False}
        else:
            lo, hi = 0, LIMIT + 1
            while hi - lo > 1:
                mid = (lo + hi) // 2
                lo, hi = (mid, hi) if fits(mid, args, work) else (lo, mid)
                print(f"ballast {mid}: {'fits' if lo == mid else 'too big'}", flush=True)
            result = {"peak_stack_floats": LIMIT - lo, "fits": True}
    result.update(limit=LIMIT, variant=args.variant, derepeat=args.derepeat, normal_map=args.normal_map)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
