#!/usr/bin/env python3
"""The SLAM peer of docs/SLAM.md: Open3D's RGB-D odometry (open3d-cpu 0.20, hybrid photometric +
geometric term, multi-scale), fed the same frames and the same calibrated depth D^m as synchmr's
SLAM (people's pixels removed from the depth, as synchmr removes them from its weights), chained
frame to frame. Writes PEER.tum and prints both trajectories' ATE side by side, measured by
`synchmr eval` (the same association and Umeyama alignment for both).

Usage: python tools/open3d_peer.py SYNCHMR_BINARY SEQUENCE RECONSTRUCTION
  (RECONSTRUCTION: `synchmr run SEQUENCE --out RECONSTRUCTION` with the default slam mode)
Install Open3D with `SYNCHMR_PEERS=1 bash tools/setup.sh` (or `make peers`).
"""
import json
import os
import subprocess
import sys
import time

import numpy as np

try:
    import open3d as o3d
except ImportError:
    sys.exit("open3d is not installed: run `SYNCHMR_PEERS=1 bash tools/setup.sh` (make peers)")
from PIL import Image


def quat_from_matrix(r):
    w = np.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = np.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2
    y = np.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2])) / 2
    z = np.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2])) / 2
    x = np.copysign(x, r[2, 1] - r[1, 2])
    y = np.copysign(y, r[0, 2] - r[2, 0])
    z = np.copysign(z, r[1, 0] - r[0, 1])
    q = np.array([x, y, z, w])
    return q / np.linalg.norm(q)


def frame_file(folder, i, exts):
    """Frame i's file in folder: the first of exts that exists (folders of earlier builds)."""
    for ext in exts:
        p = f"{folder}/{i:06d}.{ext}"
        if os.path.exists(p):
            return p
    sys.exit(f"{folder}: no frame {i:06d} ({', '.join(exts)})")


def read_depth(path):
    """A depth map: `.npy`, or the depth PNG of docs/FORMAT.md (16-bit, log-quantised)."""
    if path.endswith(".npy"):
        return np.load(path).astype(np.float64)
    img = Image.open(path)
    chunk = img.text.get("synchmr-depth", "")
    fields = dict(kv.split("=") for kv in chunk.split()[1:])
    v = np.asarray(img).astype(np.float64)
    return np.where(v > 0, np.exp(float(fields["ln_min"]) + (v - 1.0) * float(fields["step"])), np.nan)


def calibrated_depth(recon, i, calibration):
    """D^m: the depth prior through calibration.json's map (docs/FORMAT.md)."""
    d = read_depth(frame_file(f"{recon}/stages/depth/depth", i, ["png", "npy"]))
    p0, p1 = calibration["per_frame"][i]
    if calibration.get("space", "depth") == "disparity":
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.where(d > 0, 1.0 / np.maximum(p0 / d + p1, 1e-3), np.nan)
    else:
        d = p0 * d + p1
    return np.maximum(d, 1e-3)


def main():
    binary, seq, recon = sys.argv[1:4]
    manifest = json.load(open(f"{recon}/reconstruction.json"))
    k = manifest["intrinsics"]
    n, fps = manifest["frame_count"], manifest["fps"]
    intr = o3d.camera.PinholeCameraIntrinsic(k["width"], k["height"], k["fx"], k["fy"], k["cx"], k["cy"])

    calibration = json.load(open(f"{recon}/stages/calibrate/calibration.json"))

    def rgbd(i):
        rgb = np.asarray(Image.open(frame_file(f"{recon}/stages/decode/frames", i, ["jpg", "png"])).convert("RGB"))
        depth = calibrated_depth(recon, i, calibration).astype(np.float32)
        masks = np.asarray(Image.open(f"{recon}/stages/people/masks/{i:06d}.png"))
        depth = np.where((masks > 0) | ~np.isfinite(depth), 0.0, depth).astype(np.float32)
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(rgb)), o3d.geometry.Image(depth),
            depth_scale=1.0, depth_trunc=20.0, convert_rgb_to_intensity=True)

    option = o3d.pipelines.odometry.OdometryOption()
    hybrid = o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()
    t0 = time.time()
    poses = [np.eye(4)]
    prev = rgbd(0)
    motion = np.eye(4)
    failures = 0
    for i in range(1, n):
        cur = rgbd(i)
        ok, t_prev_from_cur, _ = o3d.pipelines.odometry.compute_rgbd_odometry(cur, prev, intr, motion, hybrid, option)
        if not ok:
            failures += 1
            t_prev_from_cur = motion  # constant velocity through a failure
        poses.append(poses[-1] @ t_prev_from_cur)
        motion = t_prev_from_cur
        prev = cur
    seconds = time.time() - t0
    os.makedirs(f"{recon}/peers", exist_ok=True)
    out = f"{recon}/peers/open3d.tum"
    with open(out, "w") as f:
        f.write("# Open3D RGB-D odometry (hybrid term) on the calibrated depth, world_from_cam\n")
        for i, m in enumerate(poses):
            q = quat_from_matrix(m[:3, :3])
            f.write(f"{i / fps:.9f} {m[0, 3]:.9f} {m[1, 3]:.9f} {m[2, 3]:.9f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}\n")

    def ate(est):
        r = subprocess.run([binary, "eval", "--est-traj", est, "--gt-traj", f"{seq}/gt/cameras.tum", "--json"], capture_output=True, text=True, check=True)
        return json.loads(r.stdout)

    ours = ate(f"{recon}/stages/slam/cameras.tum")
    peer = ate(out)
    report = json.load(open(f"{recon}/report.json"))
    slam_s = next((s["seconds"] for s in report["stages"] if s["stage"] == "slam"), float("nan"))

    def get(m, key):
        node = m
        for part in key.split("."):
            node = node[part]
        return node
    length = get(ours, "camera.gt_path_length_m")
    print(f"{seq}: {n} frames, camera path {length:.2f} m")
    print("| method | ATE-Sim(3) mm | % path | ATE-SE(3) mm | % path | scale | seconds |")
    print("|---|---|---|---|---|---|---|")
    for name, m, s in (("synchmr (rgb-calibrated-mask)", ours, slam_s), (f"Open3D RGB-D odometry{f' ({failures} failed pairs)' if failures else ''}", peer, seconds)):
        print(f"| {name} | {get(m, 'camera.ate_sim3_m') * 1e3:.1f} | {get(m, 'camera.ate_sim3_pct_of_path'):.2f} | "
              f"{get(m, 'camera.ate_se3_m') * 1e3:.1f} | {get(m, 'camera.ate_se3_pct_of_path'):.2f} | {get(m, 'camera.scale'):.4f} | {s:.1f} |")


if __name__ == "__main__":
    main()
