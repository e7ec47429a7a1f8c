#!/usr/bin/env python3
"""The floor of a reconstruction of a real clip, without ground truth (`make floor-real`): what a
user sees when the people stand on the ground. For OUT (a `synchmr run` folder):

  - world.json: whether a floor was found, its note;
  - per person, over the frames observed: the lower foot's sole (mean of its 8 lowest vertices) from
    the floor plane (its 75th percentile of |height|), and the head joint's height above the lower
    foot (median);
  - the scene: the median |height| of the static cloud's points within 0.5 m of the floor, and the
    share of the cloud there (a road receding from the camera is mostly floor; a sheet facing it is
    not).

The issue's targets on forest_walk: lower foot within 5 cm (75th percentile), head 1.4-1.9 m above
the feet, the floor points within 10 cm (median). Prints one line per clip; exits 0 (a bench, not
a test: the clips have no truth).

Usage: python tools/check_floor_real.py OUT [OUT ...]
"""
import json
import os
import struct
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from lbs_reference import lbs  # noqa: E402

FEET = [[7, 10], [8, 11]]


def quat_matrix(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def read_ply(path):
    data = open(path, "rb").read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode()
    n = int(next(l for l in header.split("\n") if l.startswith("element vertex")).split()[2])
    props = [l.split() for l in header.split("\n") if l.startswith("property")]
    dt = np.dtype([(p[2], "<f4" if p[1] == "float" else "u1") for p in props])
    return np.frombuffer(data[end:end + n * dt.itemsize], dtype=dt)


def foot_vertices(model):
    weights = model["weights"]
    dominant = weights.argmax(axis=1)
    return [np.where(np.isin(dominant, chain))[0] for chain in FEET]


def check(out, model):
    world = json.load(open(f"{out}/stages/place/world.json"))
    name = os.path.basename(os.path.normpath(out))
    if world["frame"] != "gravity":
        return f"{name}: no floor ({world['note']})"
    floor = world["floor"]
    n, h = np.array(floor["normal_in_slam"]), floor["height_in_slam"]
    feet = foot_vertices(model)
    bodies = "refine" if os.path.isdir(f"{out}/stages/refine/bodies") else "place"
    lines = []
    for f in sorted(os.listdir(f"{out}/stages/{bodies}/bodies")):
        t = np.load(f"{out}/stages/{bodies}/bodies/{f}")
        observed = ~t["interpolated"].astype(bool) if "interpolated" in t.files else np.ones(len(t["frame_ids"]), bool)
        soles, heads = [], []
        for i in np.where(observed)[0]:
            v, j = lbs(model, t["betas"][i], np.concatenate([t["global_orient"][i], t["body_pose"][i]]), t["transl"][i], False)
            heights = [np.sort(v[idx] @ n)[:8].mean() for idx in feet]
            low = min(heights)
            soles.append(low - h)
            heads.append(j[15] @ n - low)
        soles, heads = np.abs(np.array(soles)), np.array(heads)
        lines.append(f"person {int(t['track_id'])}: {len(soles)} frames, lower foot from the floor p75 "
                     f"{np.percentile(soles, 75) * 100:.1f} cm, head {np.median(heads):.2f} m above it")
    cloud = read_ply(f"{out}/stages/scene/cloud.ply")
    static = cloud["human"] == 0 if "human" in cloud.dtype.names else np.ones(len(cloud), bool)
    p = np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=1)[static].astype(float)
    d = p @ n - h
    near = np.abs(d) < 0.5
    scene = (f"scene: {near.mean() * 100:.0f} % of {len(p)} static points within 0.5 m of the floor, their median "
             f"|height| {np.median(np.abs(d[near])) * 100:.1f} cm" if near.any() else f"scene: none of {len(p)} points near the floor")
    return f"{name}: {world['note']}\n  " + "\n  ".join(lines + [scene])


def main():
    model = {k: v for k, v in np.load("assets/body/anny_smpl24.npz").items()}
    model = {k: (v.astype(np.float64) if v.dtype.kind == "f" else v) for k, v in model.items()}
    for out in sys.argv[1:]:
        print(check(out, model))


if __name__ == "__main__":
    main()
