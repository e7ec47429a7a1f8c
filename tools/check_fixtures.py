#!/usr/bin/env python3
"""Re-runs the independent references (evo_ape, the numpy LBS) into a temp folder and checks that
the committed fixtures under tests/fixtures/ are exactly what they produce, so the Rust tests
compare against the real tools, not against numbers that drifted. Run by `make test`."""
import json
import subprocess
import sys
import tempfile

import numpy as np

PY = sys.executable


def close(a, b, path):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), f"{path}: keys differ"
        for k in a:
            close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (int, float)):
        assert abs(a - b) <= 1e-9 * max(1.0, abs(b)), f"{path}: committed {a}, evo now gives {b}"


def main():
    with tempfile.TemporaryDirectory() as d:
        subprocess.run([PY, "tools/evo_fixtures.py", "--out", f"{d}/evo"], check=True, stdout=subprocess.DEVNULL)
        subprocess.run([PY, "tools/lbs_reference.py", "--out", d], check=True, stdout=subprocess.DEVNULL)
        committed = json.load(open("tests/fixtures/evo/expected.json"))["cases"]
        fresh = json.load(open(f"{d}/evo/expected.json"))["cases"]
        close(committed, fresh, "evo")
        for name in ("lbs_golden.npz", "tiny_smpl.npz"):
            a, b = np.load(f"tests/fixtures/{name}"), np.load(f"{d}/{name}")
            assert sorted(a.files) == sorted(b.files), f"{name}: keys differ"
            for k in a.files:
                assert np.allclose(a[k], b[k], rtol=0, atol=1e-12), f"{name}:{k} differs from the reference"
    print("fixtures: evo ATE (4 cases x 2 alignments) and numpy LBS (3 cases x 3 models) reproduce the committed files")


if __name__ == "__main__":
    main()
