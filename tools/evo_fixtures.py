#!/usr/bin/env python3
"""Regenerates tests/fixtures/evo/: trajectory pairs and the ATE numbers evo itself computes for
them (`evo_ape tum GT EST -as` and `-a`), which tests/eval.rs holds `synchmr eval` to (1e-6 m).

Cases: a Sim(3)-displaced noisy estimate; one with timestamp offsets and dropped poses (tests
association); a rigidly displaced one; a nearly static one.
Run: ~/.cache/synchmr/venv/bin/python tools/evo_fixtures.py   (the setup script installs evo)
"""
import json
import os
import subprocess
import tempfile
import zipfile

import numpy as np

EVO_APE = os.path.join(os.path.dirname(__import__("sys").executable), "evo_ape")


def quat_from_rotvec(r):
    theta = np.linalg.norm(r)
    if theta < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    axis = r / theta
    return np.concatenate([axis * np.sin(theta / 2), [np.cos(theta / 2)]])


def rotmat(q):
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ])


def orbit(n, rng, radius=2.0):
    t = np.arange(n) / 30.0
    pos = np.stack([radius * np.cos(0.4 * t), 0.3 * np.sin(1.3 * t), radius * np.sin(0.4 * t)], 1)
    quats = np.stack([quat_from_rotvec(np.array([0.1 * np.sin(t_), -0.4 * t_, 0.05])) for t_ in t])
    return t, pos, quats


def write(path, t, pos, q):
    with open(path, "w") as f:
        for i in range(len(t)):
            f.write(f"{t[i]:.6f} {pos[i,0]:.9f} {pos[i,1]:.9f} {pos[i,2]:.9f} {q[i,0]:.9f} {q[i,1]:.9f} {q[i,2]:.9f} {q[i,3]:.9f}\n")


def displace(pos, q, scale, rotvec, trans, noise, rng):
    rq = quat_from_rotvec(np.array(rotvec))
    r = rotmat(rq)
    p = scale * pos @ r.T + np.array(trans) + rng.normal(0, noise, pos.shape)
    qs = np.stack([quat_mul(rq, qi) for qi in q])
    return p, qs


def evo_stats(gt, est, flag):
    with tempfile.TemporaryDirectory() as d:
        z = os.path.join(d, "res.zip")
        subprocess.run([EVO_APE, "tum", gt, est, flag, "--save_results", z, "--no_warnings"], check=True,
                       stdout=subprocess.DEVNULL, env=dict(os.environ, MPLBACKEND="Agg"))
        with zipfile.ZipFile(z) as zf:
            stats = json.loads(zf.read("stats.json"))
    return {k: stats[k] for k in ("rmse", "mean", "median", "max")}


def main():
    import argparse
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="tests/fixtures/evo")
    OUT = ap.parse_args().out
    rng = np.random.default_rng(11)
    os.makedirs(OUT, exist_ok=True)
    cases = {}
    t, pos, q = orbit(200, rng)

    specs = {
        "sim3_noisy": dict(scale=0.42, rotvec=[0.2, 1.0, -0.3], trans=[3.0, -1.0, 0.5], noise=0.01),
        "rigid": dict(scale=1.0, rotvec=[0.0, 0.3, 0.0], trans=[-0.5, 0.2, 1.0], noise=0.02),
        "scaled_up": dict(scale=3.1, rotvec=[1.2, 0.0, 0.4], trans=[0.0, 0.0, 0.0], noise=0.05),
    }
    for name, s in specs.items():
        p, qq = displace(pos, q, rng=rng, **s)
        write(f"{OUT}/{name}_gt.txt", t, pos, q)
        write(f"{OUT}/{name}_est.txt", t, p, qq)
    # Association: the estimate's stamps are jittered by up to 4 ms and every 7th pose is missing;
    # the ground truth runs at 60 Hz so that each estimate has two candidates.
    t60, pos60, q60 = orbit(400, rng)
    t60 = t60 / 2.0
    keep = [i for i in range(0, 400, 2) if (i // 2) % 7 != 3]
    p, qq = displace(pos60[keep], q60[keep], 0.8, [0.1, -0.2, 0.3], [1.0, 1.0, 1.0], 0.01, rng)
    write(f"{OUT}/assoc_gt.txt", t60, pos60, q60)
    write(f"{OUT}/assoc_est.txt", t60[keep] + rng.uniform(-0.004, 0.004, len(keep)), p, qq)

    for name in list(specs) + ["assoc"]:
        gt, est = f"{OUT}/{name}_gt.txt", f"{OUT}/{name}_est.txt"
        cases[name] = {"sim3": evo_stats(gt, est, "-as"), "se3": evo_stats(gt, est, "-a")}
    with open(f"{OUT}/expected.json", "w") as f:
        json.dump({"generator": "evo_ape tum GT EST -as / -a (evo 1.38.1)", "cases": cases}, f, indent=2)
    print(f"wrote {OUT}: {len(cases)} cases")


if __name__ == "__main__":
    main()
