"""Mutation runner: one-line edits the test suite must catch (issue 14, section 4).

Each mutant is a file, an exact text found once in it, its replacement, and the
test node ids that must break it. The repository's files (git's tracked and
untracked-but-not-ignored files; the working tree is never touched) are copied to
a temporary folder; the named tests run there once unmutated (they must pass),
then each mutant is applied alone, its tests run with pytest, and the file is put
back. A mutant is "killed" when at least one of its tests fails, "survived" when
all pass, "error" when pytest could not run them (exit status other than 0 and 1,
a timeout, or an old text not found exactly once).

Run before a release:

    .venv/bin/python tests/bench/mutants.py            # every mutant
    .venv/bin/python tests/bench/mutants.py -k coat    # the mutants whose name contains "coat"
    .venv/bin/python tests/bench/mutants.py --list

Writes out/mutants.json (``-o`` to change it); exits 1 if any mutant survived or
errored, or if a named test fails on the unmutated copy.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


@dataclasses.dataclass(frozen=True)
class Mutant:
    name: str
    path: str          # relative to the repository root: a file, or a folder holding the one file with ``old``
    old: str           # exact text, found exactly once in the file
    new: str
    tests: tuple       # pytest node ids that must break it
    why: str = ""      # what the edit breaks


F, E, C, H, FO = "fitter/fitting", "lab/evaluate.py", "fitter/cli.py", "fitter/acquire/hdr.py", "fitter/formats"
OSL, NG = "shaders/osl/woodscan_wood.osl", "shaders/node_group.py"
MF, EV, IN, OU, SW = ("tests/test_mutants_fit.py", "tests/test_evaluate.py", "tests/test_mutants_inputs.py",
                      "tests/test_mutants_output.py", "tests/test_shader_weights.py")

def locate(root, mutant):
    """The file of ``mutant`` under ``root``: its path, or the one file below a folder path that holds
    its old text (the first file if none or several do; the count is reported then)."""
    path = root / mutant.path
    if not path.is_dir():
        return path
    files = sorted(p for p in path.rglob("*") if p.is_file() and p.suffix in (".py", ".osl"))
    holding = [p for p in files if mutant.old in p.read_text()]
    return holding[0] if len(holding) == 1 else files[0]


MUTANTS = [
    # --- the fitter
    Mutant("no elevation starts", F, "elevation_starts_deg: tuple = (-45.0, -30.0, -15.0, 15.0, 30.0, 45.0)",
           "elevation_starts_deg: tuple = ()", (f"{MF}::test_elevation_starts_find_steep_fibers",),
           "the extra elevation starts removed (default)"),
    Mutant("elevation starts ignored", F,
           "starts = [elevation] + [np.full_like(elevation, math.radians(e)) for e in options.elevation_starts_deg]",
           "starts = [elevation]", (f"{MF}::test_elevation_starts_find_steep_fibers",),
           "the extra elevation starts removed (in fit_band)"),
    Mutant("one axis candidate", F, "axis_candidates: int = 2", "axis_candidates: int = 1",
           (f"{MF}::test_axis_90_degrees_away_competes",), "the axis 90 degrees away not tried (default)"),
    Mutant("axis 90 degrees away ignored", F,
           "candidates = [best_axis, best_axis + np.pi / 2][:options.axis_candidates]",
           "candidates = [best_axis]", (f"{MF}::test_axis_90_degrees_away_competes",),
           "the axis 90 degrees away not tried (in fit_band)"),
    Mutant("no axis penalty", F, "axis_penalty: float = 0.5", "axis_penalty: float = 0.0",
           (f"{MF}::test_axis_penalty_picks_the_planar_fiber_axis",), "the thesis's penalty off (default)"),
    Mutant("axis penalty ignored", F, "        weight *= penalty\n", "        weight *= 0.0\n",
           (f"{MF}::test_axis_penalty_picks_the_planar_fiber_axis",), "the thesis's penalty off (in symmetry_axis)"),
    Mutant("no Newton steps", F, "def symmetry_axis(grey, rings, samples=0, penalty=0.5, newton_steps=2):",
           "def symmetry_axis(grey, rings, samples=0, penalty=0.5, newton_steps=0):",
           (f"{MF}::test_newton_steps_put_the_fold_axis_between_grid_axes",), "the fold axis from the parabola alone"),
    Mutant("baseline percentile 30", F, "baseline_percentile: float = 6.0", "baseline_percentile: float = 30.0",
           (f"{MF}::test_fast_fit_accuracy",), "thesis 6th-percentile baseline -> 30th"),
    Mutant("no IRLS reweighting", F, "        np.multiply(fitted, fitted, out=weight)\n", "        weight = weight\n",
           (f"{MF}::test_irls_reweighting_rejects_noise_and_outliers",), "weights stay y^2 (one weighted fit)"),
    Mutant("one IRLS step", F, "def irls_gaussian(x, y, iterations=10,", "def irls_gaussian(x, y, iterations=1,",
           (f"{MF}::test_irls_reweighting_rejects_noise_and_outliers",), "at most 1 IRLS step instead of 10"),
    Mutant("tail search skipped", F, "        if options.tail_elevations_deg and start is None:\n", "        if False:\n",
           ("tests/test_steep.py::test_steep_fit_reaches_the_residual_of_the_truth",),
           "steep pixels not searched again over elevations x widths (fit_band)"),
    Mutant("no steep-fiber warning", "fitter/pipeline/sinks.py",
           """    if report["rings"] == 1 and share > STEEP_WARN_SHARE:""", "    if False:",
           ("tests/test_steep.py::test_one_ring_capture_of_steep_fibers_warns",),
           "a one-ring capture of steep fibers not warned about (report.json)"),
    Mutant("colours not clamped", F, "k_d, k_f = np.maximum(k_d, 0.0), np.maximum(k_f, 0.0)", "k_d, k_f = k_d, k_f",
           (f"{MF}::test_colour_solve_is_non_negative_least_squares",), "non-negativity dropped from the colour solve"),
    Mutant("colours not re-solved", F, "    only_f = k_d < 0\n", "    only_f = k_d < -np.inf\n",
           (f"{MF}::test_colour_solve_is_non_negative_least_squares",),
           "a negative k_d clamped to 0 without re-solving k_f"),
    # --- scoring
    Mutant("fiber angle / 10", E, "return np.degrees(np.arccos(np.clip(dot, 0.0, 1.0)))",
           "return np.degrees(np.arccos(np.clip(dot, 0.0, 1.0))) / 10",
           (f"{EV}::test_fiber_angle_is_the_angle_between_axes_sign_invariant",
            f"{EV}::test_score_reports_the_errors_made"),
           "evaluate.fiber_angle_deg returns a tenth of the angle"),
    Mutant("relative error / 10", E, "/ np.maximum(np.abs(truth), floor)", "/ np.maximum(10 * np.abs(truth), floor)",
           (f"{EV}::test_relative_error", f"{EV}::test_score_reports_the_errors_made"),
           "relative_error divides by 10x the truth"),
    # --- output safety and input checks
    Mutant("render writes in place", C, "with formats.atomic_file(output, inputs=[args.maps]) as staging:",
           "for staging in [output]:",
           ("tests/test_output_safety.py::test_render_refuses_a_folder_and_an_input_and_leaves_nothing",),
           "render writes straight to its output (no staging file, no input check)"),
    Mutant("maps writer takes NaN", FO, "            if not np.isfinite(maps[name]).all():\n",
           "            if False:\n",
           (f"{OU}::test_maps_writer_refuses_a_band_with_nan", f"{OU}::test_a_fit_that_makes_nan_writes_nothing"),
           "MapsWriter.write_rows accepts NaN (the streamed path)"),
    Mutant("point light intensity defaults to 1", FO, """if "intensity" not in raw and white is None:""", "if False:",
           (f"{IN}::test_point_light_without_intensity",), "a point light without 'intensity' taken as (1, 1, 1)"),
    Mutant("mixed bit depths accepted", H, "        if len(kinds) > 1:\n", "        if False:\n",
           (f"{IN}::test_brackets_of_mixed_bit_depth",), "brackets of one light of different bit depths merged"),
    Mutant("mask of any type", FO, """        mask = _file_name(mask, path, "'mask'")\n""", "        pass\n",
           (f"{IN}::test_mask_that_is_not_a_file_name",), "a mask that is not a string accepted"),
    # --- the artist BSDF
    # The OSL's fiber term is lobes along the highlight band (docs/shaders.md): their weights x3, their
    # width across the band x3. (Its single lobe, FiberLobe 0, with the grazing bound, is no longer the
    # default; the node group still has it, mutated below.)
    Mutant("OSL band weights x3", OSL,
           "                fiber += (FiberGain * wts[j] * fiber_color)",
           "                fiber += (3.0 * FiberGain * wts[j] * fiber_color)",
           (f"{SW}::test_fiber_highlight_matches_the_model[osl]",), "the OSL's band lobes 3x too strong"),
    Mutant("OSL band lobes 3x wide", OSL, "            axs[j] = a_x;", "            axs[j] = min(3.0 * a_x, BandMaxAlpha);",
           ("tests/test_material_objects.py::test_fiber_lobes_follow_the_model_under_any_light",),
           "the OSL's band lobes 3x wider across the band than the model's fall-off"),
    Mutant("node-group band weights x3", NG, """b.link(b.scale(colour, wts[j].v), glossy.inputs["Color"])""",
           """b.link(b.scale(colour, (wts[j] * 3.0).v), glossy.inputs["Color"])""",
           (f"{SW}::test_fiber_highlight_matches_the_model[node_group]",),
           "the node group's band lobes weighted 3x"),
    Mutant("node-group band tangent wrong", NG, """b.link(tng[j].v, glossy.inputs["Tangent"])""",
           """b.link(nrm[j].cross(tng[j]).v, glossy.inputs["Tangent"])""",
           (f"{SW}::test_fiber_highlight_matches_the_model[node_group]",),
           "the band lobes' tangent along N x T instead of T (each lobe turned 90 degrees)"),
    Mutant("node-group horizon fit off", NG, """axs[j], ays[j] = across.where(ax_fit, axs[j]), along.where(ay_fit, ays[j])""",
           "pass",
           ("tests/test_material_objects.py::test_no_fiber_light_on_the_terminator[node_group]",),
           "the band lobes keep their widths toward the horizon (version 10's terminator fireflies)"),
    Mutant("OSL coat x5", OSL, "dielectric_bsdf(frame_z, vector(0.0), color(CoatWeight),",
           "dielectric_bsdf(frame_z, vector(0.0), color(5.0 * CoatWeight),",
           (f"{SW}::test_coat_matches_the_model[osl]",), "OSL clear coat 5x too strong"),
    Mutant("EEVEE render error skipped", "lab/blender_scene.py",
           "    light = bpy.data.objects.new(name, capture_rig.point_light(name, intensity_rgb))\n",
           "    raise RuntimeError(\"Error: a light of the scene failed\")\n",
           ("tests/test_shaders.py::test_node_group_renders_in_eevee",),
           "an error rendering the node group in EEVEE (here: adding its light) taken for 'EEVEE cannot start'"),
    Mutant("node-group coat roughness x3", NG, """b.link(src["Coat Roughness"], coat_bsdf.inputs["Roughness"])""",
           """b.link(b.mul(src["Coat Roughness"], 3.0), coat_bsdf.inputs["Roughness"])""",
           (f"{SW}::test_coat_matches_the_model[node_group]",), "node-group clear coat 3x too rough"),
]


def repository_files(root):
    """Paths (relative) of the files a clone of the repository has, plus untracked ones not ignored."""
    try:
        out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=root, check=True,
                             capture_output=True).stdout.decode()
        return [p for p in out.split("\0") if p and (root / p).is_file() and not (root / p).is_symlink()]
    except (OSError, subprocess.CalledProcessError):
        skip = {".git", ".venv", "out", "build", "__pycache__", ".pytest_cache"}
        return [str(p.relative_to(root)) for p in root.rglob("*")
                if p.is_file() and not p.is_symlink() and not skip & set(p.relative_to(root).parts)]


def copy_repository(root, target):
    """Copy the repository's files to ``target`` and make it a git repository of one commit
    (some tests list the tracked files with git)."""
    for rel in repository_files(root):
        dest = target / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / rel, dest)
    git = ["git", "-c", "user.name=woodscan-mutants", "-c", "user.email=mutants@localhost",
           "-c", "commit.gpgsign=false"]
    for command in (["init", "-q"], ["add", "-A"], ["commit", "-q", "-m", "copy for the mutation runner"]):
        subprocess.run(git + command, cwd=target, check=True, capture_output=True)


def run_tests(copy, nodes, timeout, first_failure=True):
    """pytest on ``nodes`` inside the copy: (status, ["node - reason" of each failure], seconds, output tail)."""
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")   # no stale bytecode between mutants
    start = time.perf_counter()
    try:
        command = [sys.executable, "-m", "pytest", "-q", "-rfE", "-p", "no:cacheprovider",
                   *(["-x"] if first_failure else []), *nodes]
        proc = subprocess.run(command, cwd=copy, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", [], time.perf_counter() - start, ""
    seconds = time.perf_counter() - start
    # -rfE summary lines: "FAILED node - reason"
    failed = [line.split(" ", 1)[1] for line in proc.stdout.splitlines() if line.startswith(("FAILED ", "ERROR "))]
    status = {0: "passed", 1: "failed"}.get(proc.returncode, f"pytest exit {proc.returncode}")
    return status, failed, seconds, "\n".join((proc.stdout + proc.stderr).splitlines()[-15:])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("-k", dest="select", help="only mutants whose name contains this (case-insensitive)")
    parser.add_argument("-o", "--output", default=str(REPO / "out" / "mutants.json"))
    parser.add_argument("--list", action="store_true", help="list the mutants and exit")
    parser.add_argument("--no-baseline", action="store_true", help="skip the unmutated run of the named tests")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds per pytest run")
    parser.add_argument("--against", metavar="PYTEST_ARGS",
                        help="run these pytest arguments (one string) for every mutant instead of its named tests, "
                             "e.g. to see what the rest of the suite catches")
    parser.add_argument("--every-failure", action="store_true",
                        help="run every named test of a mutant (default: stop at its first failure)")
    args = parser.parse_args(argv)
    mutants = [m for m in MUTANTS if not args.select or args.select.lower() in m.name.lower()]
    if args.list:
        for m in mutants:
            print(f"{m.name}: {m.path}: {m.why}\n    tests: {' '.join(m.tests)}")
        return 0
    if not mutants:
        print(f"no mutant matches {args.select!r}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    results = []
    with tempfile.TemporaryDirectory(prefix="woodscan-mutants-") as tmp:
        copy = Path(tmp) / "repo"
        copy_repository(REPO, copy)
        baseline = None
        if not args.no_baseline:
            nodes = shlex.split(args.against) if args.against else sorted({node for m in mutants for node in m.tests})
            status, failed, seconds, tail = run_tests(copy, nodes, args.timeout)
            baseline = {"status": status, "failed": failed, "seconds": round(seconds, 1), "tests": nodes}
            print(f"unmutated: {status} ({seconds:.1f} s)", flush=True)
            if status != "passed":
                print(tail, file=sys.stderr)
        for m in mutants:
            path = locate(copy, m)
            original = path.read_text()
            found = original.count(m.old)
            if found != 1:
                row = {"status": "error", "detail": f"old text found {found} times in {m.path}", "seconds": 0.0}
            else:
                path.write_text(original.replace(m.old, m.new))
                try:
                    nodes = shlex.split(args.against) if args.against else list(m.tests)
                    status, failed, seconds, tail = run_tests(copy, nodes, args.timeout, not args.every_failure)
                finally:
                    path.write_text(original)
                state = {"failed": "killed", "passed": "survived"}.get(status, "error")
                row = {"status": state, "failed": failed, "seconds": round(seconds, 1)}
                if state == "error":
                    row["detail"] = f"{status}: {tail}"
            results.append({"name": m.name, "file": path.relative_to(copy).as_posix(), "old": m.old, "new": m.new, "tests": list(m.tests),
                            "why": m.why, **row})
            first = row.get("failed") or ["-"]
            print(f"{row['status']:9s} {row['seconds']:6.1f} s  {m.name}  ({first[0][:150]})", flush=True)
    total = time.perf_counter() - start
    summary = {status: sum(r["status"] == status for r in results) for status in ("killed", "survived", "error")}
    out = {"summary": summary, "seconds": round(total, 1), "against": args.against, "baseline": baseline,
           "mutants": results}
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps(out, indent=1) + "\n")
    print(f"{summary['killed']} killed, {summary['survived']} survived, {summary['error']} errors "
          f"in {total:.0f} s; wrote {args.output}")
    bad_baseline = baseline is not None and baseline["status"] != "passed"
    return 1 if summary["survived"] or summary["error"] or bad_baseline else 0


if __name__ == "__main__":
    sys.exit(main())
