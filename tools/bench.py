#!/usr/bin/env python3
"""Accuracy over many seeds (`make bench`): for every scenario and seed, `synchmr synth`, then
`synchmr run` and `synchmr eval` with each binary given; prints one markdown table per binary of
the median and the worst over the seeds, per scenario. Every accuracy table in docs/ comes from
here with at least 5 seeds, never from one seed.

  runs      (default) the reconstruction: ATE-Sim(3)/SE(3) % of path, scale error, calibrated
            depth δ1/REL, WA-MPJPE, W-MPJPE100, PA-MPJPE, acceleration error, foot sliding,
            penetration, IDF1, SLAM frames of low confidence, seconds per 100 frames (the run's
            stages, report.json).
  --priors  only `synchmr eval --priors`: how hard the priors are (raw depth, after the best
            affine map over the sequence and per frame, body prior, its root error's lag-1
            autocorrelation, masks).

Usage: python tools/bench.py BINARY [BINARY ...] [--seeds 5] [--first-seed 1]
           [--scenarios orbit,pan,selfie,crowd,long,static] [--long-frames 300]
           [--priors-config FILE] [--set KEY=VALUE ...] [--priors] [--json OUT]
The first binary writes the sequences, so that every binary runs on the same ones.
"""
import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile

# (column, group, key, worst is the larger value)
RUN_KEYS = [
    ("ATE-Sim(3) %", "camera", "ate_sim3_pct_of_path", True),
    ("ATE-SE(3) %", "camera", "ate_se3_pct_of_path", True),
    ("scale err", "camera", "scale_error", True),
    ("depth δ1", "depth", "delta1", False),
    ("depth REL", "depth", "rel", True),
    ("WA-MPJPE", "bodies", "wa_mpjpe_mm", True),
    ("W-MPJPE100", "bodies", "w_mpjpe100_mm", True),
    ("PA-MPJPE", "bodies", "pa_mpjpe_mm", True),
    ("accel", "bodies", "accel_error_mm", True),
    ("foot slide", "bodies", "foot_sliding_mm", True),
    ("penetration", "bodies", "penetration_mm", True),
    ("IDF1", "people", "idf1", False),
    ("up err °", "world", "up_error_deg", True),
    ("floor err m", "world", "floor_error_m", True),
    ("low-conf %", "run", "low_confidence_pct", True),
    ("lost %", "run", "lost_pct", True),
    ("s / 100 fr", "run", "seconds_per_100", True),
]
PRIOR_KEYS = [
    ("REL", "depth", "rel", True),
    ("δ1", "depth", "delta1", False),
    ("REL affine", "depth", "rel_affine", True),
    ("δ1 affine", "depth", "delta1_affine", False),
    ("REL affine/frame", "depth", "rel_affine_per_frame", True),
    ("δ1 affine/frame", "depth", "delta1_affine_per_frame", False),
    ("body PA-MPJPE", "bodies", "pa_mpjpe_mm", True),
    ("root depth %", "bodies", "root_depth_error_pct", True),
    ("root lag-1", "bodies", "root_depth_error_lag1", False),
    ("mask IoU", "masks", "iou", False),
    ("IDF1", "people", "idf1", False),
    ("ID switches", "people", "id_switches", True),
    ("tracks", "people", "tracks", True),
]


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"failed: {' '.join(cmd)}\n{r.stdout}\n{r.stderr}")
    return r.stdout


def run_metrics(binary, seq, out, sets):
    run([binary, "run", seq, "--out", out, *[x for s in sets for x in ("--set", s)]])
    m = json.loads(run([binary, "eval", out, "--gt", seq, "--json"]))
    report = json.load(open(os.path.join(out, "report.json")))
    frames = m.get("input", {}).get("frames") or 1
    slam = next((s for s in report["stages"] if s["stage"] == "slam"), None)
    summary = (slam or {}).get("summary", {})
    low, lost = summary.get("low_confidence_frames"), summary.get("lost_frames")
    m["run"] = {
        "seconds_per_100": 100 * sum(s["seconds"] for s in report["stages"]) / frames,
        "low_confidence_pct": None if low is None else 100 * low / frames,
        "lost_pct": None if lost is None else 100 * lost / frames,
    }
    return m


def cell(values, larger_is_worse):
    v = [x for x in values if x is not None and math.isfinite(x)]
    if not v:
        return "-"
    worst = max(v) if larger_is_worse else min(v)
    return f"{statistics.median(v):.3g} / {worst:.3g}"


def table(title, keys, rows):
    print(f"\n{title}\n")
    print("| scenario | " + " | ".join(k[0] for k in keys) + " |")
    print("|---|" + "---:|" * len(keys))
    for scen, ms in rows.items():
        cells = [cell([m.get(g, {}).get(k) for m in ms], worse) for _, g, k, worse in keys]
        print(f"| {scen} | " + " | ".join(cells) + " |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("binaries", nargs="+")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--scenarios", default="orbit,pan,selfie,crowd,long,static")
    ap.add_argument("--long-frames", type=int, default=300)
    ap.add_argument("--priors-config", help="the simulated priors' knobs (docs/SYNTH.md)")
    ap.add_argument("--set", action="append", default=[], help="a run config key, KEY=VALUE")
    ap.add_argument("--priors", action="store_true", help="only measure the priors")
    ap.add_argument("--json", help="also write every seed's metrics here")
    a = ap.parse_args()
    seeds = range(a.first_seed, a.first_seed + a.seeds)
    results = {b: {} for b in a.binaries}
    with tempfile.TemporaryDirectory() as d:
        for scen in a.scenarios.split(","):
            frames = ["--frames", str(a.long_frames)] if scen == "long" else []
            for seed in seeds:
                seq = f"{d}/{scen}-{seed}"
                extra = ["--priors-config", a.priors_config] if a.priors_config else []
                run([a.binaries[0], "synth", "--scenario", scen, "--seed", str(seed), *frames, *extra,
                     "--out", seq])
                for i, b in enumerate(a.binaries):
                    if a.priors:
                        m = json.loads(run([b, "eval", "--priors", seq, "--json"])).get("priors", {})
                    else:
                        m = run_metrics(b, seq, f"{seq}-out{i}", a.set)
                        shutil.rmtree(f"{seq}-out{i}", ignore_errors=True)
                    m["seed"] = seed
                    results[b].setdefault(scen, []).append(m)
                    if not a.priors:
                        c = m.get("camera", {})
                        print(f"{scen} seed {seed} [{i}]: ATE-SE(3) {c.get('ate_se3_pct_of_path', float('nan')):.2f} %, "
                              f"δ1 {m.get('depth', {}).get('delta1', float('nan')):.3f}, WA-MPJPE "
                              f"{m.get('bodies', {}).get('wa_mpjpe_mm', float('nan')):.1f} mm",
                              file=sys.stderr, flush=True)
                shutil.rmtree(seq, ignore_errors=True)
    n = f"{a.seeds} seeds ({a.first_seed}–{a.first_seed + a.seeds - 1}), long at {a.long_frames} frames"
    for b in a.binaries:
        what = "priors" if a.priors else "reconstruction"
        table(f"{what}, `{b}`, median / worst over {n}"
              + (f", priors {a.priors_config}" if a.priors_config else "")
              + (f", {' '.join(a.set)}" if a.set else ""),
              PRIOR_KEYS if a.priors else RUN_KEYS, results[b])
    if a.json:
        json.dump(results, open(a.json, "w"), indent=1)


if __name__ == "__main__":
    main()
