"""Checksums of simulated captures' images: a change to the simulator that adds an option must leave
the captures without it bit for bit the same.

    .venv/bin/python tests/bench/capture_checksum.py [-o out/capture_checksum.json]
    .venv/bin/python tests/bench/capture_checksum.py --compare out/capture_checksum.json

Runs ``python -m fitter simulate`` on each case below and writes the SHA-256 of every image's
decoded pixels (the truth maps are left out; EXR files' bytes also hold metadata). With --compare
it prints the cases that differ from a saved file and exits 1 if any do. To compare two versions,
run it in a checkout of each (``git archive REV | tar -x -C DIR``).
"""
import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from fitter import formats  # noqa: E402

CASES = {
    "oak": "--preset oak --size 96x64 --pitch 5e-5",
    "walnut_camera": "--preset walnut --size 64 --noise 0.02 --bits 10 --led-error 0.03 --camera pinhole "
                     "--vignetting 0.2 --intensity-spread 0.05 --values radiance",
    "ash_brackets": "--preset ash --size 48 --brackets 3 --white-reference 0.8 0.8 0.8",
}


def checksums():
    out = {}
    with tempfile.TemporaryDirectory() as work:
        for name, args in CASES.items():
            folder = Path(work) / name
            subprocess.run([sys.executable, "-m", "fitter", "simulate", "-o", str(folder), "-q", *args.split()],
                           check=True, cwd=ROOT)
            digests = {}
            for path in sorted(folder.iterdir()):
                if path.suffix.lower() in (".exr", ".png", ".tif", ".jpg"):
                    pixels = formats.read_image(path, (("R", "G", "B"),))
                    digests[path.name] = hashlib.sha256(pixels.tobytes()).hexdigest()
            digests["capture.json"] = hashlib.sha256((folder / "capture.json").read_bytes()).hexdigest()
            out[name] = digests
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", default=str(ROOT / "out" / "capture_checksum.json"))
    parser.add_argument("--compare", help="a saved checksum file: exit 1 where a case differs")
    args = parser.parse_args()
    now = checksums()
    if args.compare:
        saved = json.loads(Path(args.compare).read_text())
        differ = [name for name in CASES if saved.get(name) != now[name]]
        for name in differ:
            print(f"{name}: differs ({CASES[name]})")
        print(f"{len(CASES) - len(differ)} of {len(CASES)} cases the same")
        return 1 if differ else 0
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps(now, indent=1) + "\n")
    print(f"wrote {args.output}: {len(now)} cases")
    return 0


if __name__ == "__main__":
    sys.exit(main())
