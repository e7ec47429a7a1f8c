#!/usr/bin/env python3
"""Depth calibration on disparity priors (`make bench-disparity`): for every scenario and seed,

  1. the sequence with the default (metric-with-bias) depth prior, `synchmr run`, `synchmr eval`:
     the full mode's ATE-SE(3) with metric priors;
  2. the same sequence with `depth.kind = "disparity"` (affine-invariant inverse depth, as Depth
     Anything and MiDaS give it), `synchmr run` (calibration in disparity space, the default for an
     inverse-relative prior): calibrated depth δ1 / REL and ATE-SE(3);
  3. the disparity sequence calibrated in depth space instead (`--set calibrate.space=depth`, run
     up to calibrate): calibrated depth δ1 / REL;
  4. the disparity run's SLAM again without the measurement's slope about the people
     (`--from slam --set slam.depth_slope=never`): the ATE-SE(3) the slope is measured against.

Prints a markdown table of medians and worsts over the seeds.
Usage: python tools/bench_disparity.py SYNCHMR_BINARY [--seeds 5] [--scenarios orbit,...] [--long-frames 300]
"""
import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile

from bench import run  # the same subprocess wrapper as tools/bench.py


def evaluate(binary, out, seq):
    return json.loads(run([binary, "eval", out, "--gt", seq, "--json"]))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("binary")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--scenarios", default="orbit,pan,selfie,crowd,long")
    ap.add_argument("--long-frames", type=int, default=300)
    a = ap.parse_args()
    rows = {}
    with tempfile.TemporaryDirectory() as d:
        disp = f"{d}/disparity.json"
        json.dump({"depth": {"kind": "disparity"}}, open(disp, "w"))
        for scen in a.scenarios.split(","):
            frames = ["--frames", str(a.long_frames)] if scen == "long" else []
            for seed in range(1, a.seeds + 1):
                r = {}
                for label, extra in (("metric", []), ("disparity", ["--priors-config", disp])):
                    seq = f"{d}/{scen}-{seed}-{label}"
                    run([a.binary, "synth", "--scenario", scen, "--seed", str(seed), *frames, *extra, "--out", seq])
                    run([a.binary, "run", seq, "--out", f"{seq}-out"])
                    m = evaluate(a.binary, f"{seq}-out", seq)
                    r[label] = m
                    if label == "disparity":
                        r["prior"] = json.loads(run([a.binary, "eval", "--priors", seq, "--json"]))
                        run([a.binary, "run", seq, "--out", f"{seq}-depth", "--to", "calibrate",
                             "--set", "calibrate.space=depth"])
                        r["depth_space"] = evaluate(a.binary, f"{seq}-depth", seq)
                        shutil.copytree(f"{seq}-out", f"{seq}-held")
                        run([a.binary, "run", seq, "--out", f"{seq}-held", "--from", "slam",
                             "--set", "slam.depth_slope=never"])
                        r["held"] = evaluate(a.binary, f"{seq}-held", seq)
                rows.setdefault(scen, []).append(r)
                print(f"{scen} seed {seed}: disparity space δ1 {r['disparity']['depth']['delta1']:.3f}, "
                      f"depth space δ1 {r['depth_space']['depth']['delta1']:.3f}, ATE-SE(3) "
                      f"{r['disparity']['camera']['ate_se3_pct_of_path']:.2f} % (without the slope "
                      f"{r['held']['camera']['ate_se3_pct_of_path']:.2f} %, metric priors "
                      f"{r['metric']['camera']['ate_se3_pct_of_path']:.2f} %)", file=sys.stderr, flush=True)
                for label in ("metric", "disparity"):
                    for suffix in ("-out", ""):
                        subprocess.run(["rm", "-rf", f"{d}/{scen}-{seed}-{label}{suffix}"])
                for suffix in ("-depth", "-held"):
                    subprocess.run(["rm", "-rf", f"{d}/{scen}-{seed}-disparity{suffix}"])

    def stat(vals, worst):
        return f"{statistics.median(vals):.3f} / {worst(vals):.3f}"

    print(f"\nmedian / worst over {a.seeds} seeds (long: {a.long_frames} frames)\n")
    print("| scenario | prior δ1 | disparity space δ1 | REL | depth space δ1 | REL | ATE-SE(3) % disparity priors | without the slope | metric priors | ratio of medians |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for scen, rs in rows.items():
        g = lambda k, a, b: [r[k][a][b] for r in rs]  # noqa: E731
        prior = [r["prior"]["priors"]["depth"]["delta1"] if "priors" in r["prior"] else float("nan") for r in rs]
        ate_d = g("disparity", "camera", "ate_se3_pct_of_path")
        ate_m = g("metric", "camera", "ate_se3_pct_of_path")
        ate_h = g("held", "camera", "ate_se3_pct_of_path")
        print(f"| {scen} | {stat(prior, min)} | {stat(g('disparity', 'depth', 'delta1'), min)} | "
              f"{stat(g('disparity', 'depth', 'rel'), max)} | {stat(g('depth_space', 'depth', 'delta1'), min)} | "
              f"{stat(g('depth_space', 'depth', 'rel'), max)} | {stat(ate_d, max)} | {stat(ate_h, max)} | {stat(ate_m, max)} | "
              f"{statistics.median(ate_d) / max(statistics.median(ate_m), 1e-9):.2f} |")


if __name__ == "__main__":
    main()
