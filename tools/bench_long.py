#!/usr/bin/env python3
"""Long videos (`make bench-long`): memory, disk and time as the clip grows. For each length in
--frames: `synchmr synth --scenario long --frames N`, then `synchmr run`; prints per stage the
seconds, seconds per 100 frames, peak resident memory and disk (from the run's report.json), the
whole run's peak, and the reconstruction folder's size per 1,000 frames. The sequences are deleted
as they are done (a 9,000-frame one is about 5 GB).

The accuracy the compact files keep is measured by tools/bench.py with the builds before and after
(`python tools/bench.py OLD NEW`: the same sequences through both).

Usage: python tools/bench_long.py SYNCHMR_BINARY [--frames 300,1000,3000,9000] [--workdir DIR]
"""
import argparse
import json
import os
import shutil
import tempfile
import time

from bench import run  # the same subprocess wrapper as tools/bench.py


def folder_mb(path):
    total = 0
    for root, _, files in os.walk(path):
        total += sum(os.path.getsize(os.path.join(root, f)) for f in files)
    return total / 2**20


def scale(a):
    work = a.workdir or tempfile.mkdtemp(prefix="synchmr-long-")
    print("| frames | stage | seconds | s / 100 frames | peak MiB | disk MiB |")
    print("|---:|---|---:|---:|---:|---:|")
    totals = []
    for n in [int(x) for x in a.frames.split(",")]:
        seq, out = f"{work}/long-{n}", f"{work}/long-{n}-out"
        shutil.rmtree(seq, ignore_errors=True)
        shutil.rmtree(out, ignore_errors=True)
        t0 = time.time()
        run([a.binary, "synth", "--scenario", "long", "--frames", str(n), "--seed", str(a.seed), "--out", seq])
        synth_s = time.time() - t0
        run([a.binary, "run", seq, "--out", out])
        report = json.load(open(f"{out}/report.json"))
        for s in report["stages"]:
            print(f"| {n} | {s['stage']} | {s['seconds']:.1f} | {100 * s['seconds'] / n:.2f} | "
                  f"{s.get('peak_rss_mb') or 0:.0f} | {s.get('disk_mb') or 0:.1f} |")
        # Without the metrics.json the run writes against the truth (its eval is not the pipeline).
        disk = folder_mb(out) - os.path.getsize(f"{out}/metrics.json") / 2**20
        stage_s = sum(s["seconds"] for s in report["stages"])
        totals.append((n, stage_s, report["peak_rss_mb"], disk, synth_s, folder_mb(seq)))
        if not a.keep:
            shutil.rmtree(seq, ignore_errors=True)
    print()
    print("| frames | stages s | s / 100 frames | peak MiB | reconstruction MB | MB / 1,000 frames | synth s | sequence MB |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for n, s, peak, disk, synth_s, seq_mb in totals:
        print(f"| {n} | {s:.0f} | {100 * s / n:.2f} | {peak:.0f} | {disk * 1.048576:.0f} | "
              f"{disk * 1.048576 * 1000 / n:.0f} | {synth_s:.0f} | {seq_mb * 1.048576:.0f} |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("binary")
    ap.add_argument("--frames", default="300,1000,3000,9000")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workdir")
    ap.add_argument("--keep", action="store_true", help="keep the sequences")
    scale(ap.parse_args())


if __name__ == "__main__":
    main()
