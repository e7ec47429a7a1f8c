#!/usr/bin/env python3
"""Opens synchmr's exports in Blender (the bpy module, PyPI bpy==4.5.17) the way an artist does,
through the import script every glTF/USD/BVH export writes beside itself, and checks what Blender
shows against references that share no code with synchmr's writers:

  1. sources: the ground truth of every synthetic scenario (40 frames) and a `synchmr run`
     reconstruction; each exported as glb, usda and bvh (+ npz bodies and a TUM trajectory as
     the references' input); each scene opened by running its NAME.EXT.blender.py in bpy;
  2. after each import: one armature per track; the scene's fps and frame range as the source's;
     glTF/USD: the cloud present with the exported number of points, the scene camera set and a
     body joint projected through it on the OpenCV pixel of the source's intrinsics and pose
     (0.01 px);
  3. glTF/USD: skinned vertices at three frames against an independent numpy LBS of the exported
     bodies (tools/lbs_reference.py): within 1 mm; every format: the armature's joints against the
     LBS joints, within 1 mm; BVH: 24 joints, one key per frame, matching the glTF's joints;
  4. FBX: the glb's script run as its own process with --fbx (as `blender --background --python
     NAME.glb.blender.py -- --fbx OUT.fbx` runs it), the FBX imported again: the same vertex and
     joint checks;
  5. the floor: ground truth is +y up with its floor at y = 0, so the cloud's floor must sit at
     Blender's z = 0; a reconstruction's world is gravity-aligned (stages/place/world.json), so
     over every third frame where the true person stands on the floor, its skinned mesh has its
     lowest vertex within 5 cm of Blender's z = 0 (median per person);
  6. planted defects (a joint offset in a BVH, a script that sets the wrong fps, glTF keys read at
     the wrong rate) must fail the checks, so a pass means something.

Usage: $SYNCHMR_CACHE/bpy-venv/bin/python tools/check_dcc.py SYNCHMR_BINARY
"""
import json
import os
import re
import runpy
import subprocess
import sys
import tempfile

import numpy as np

import bpy
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from lbs_reference import lbs  # noqa: E402

TOL_M = 1e-3
TOL_PX = 0.01
SCENARIOS = os.environ.get("DCC_SCENARIOS", "orbit,pan,selfie,crowd,long").split(",")
FRAMES = 40
# glTF, USD and BVH are +Y up; Blender's importers turn that to +Z up: (x, y, z) -> (x, -z, y).
Y_UP_TO_BLENDER = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
# C of docs/EXPORT.md: ground truth is +y up already, and so is a reconstruction's gravity-aligned
# world (without a floor it would be the first camera's OpenCV frame, C = diag(1, -1, -1)).
C_GROUND_TRUTH = np.eye(3)
C_RECONSTRUCTION = np.eye(3)


class CheckFailed(Exception):
    pass


def check(ok, message):
    if not ok:
        raise CheckFailed(message)


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"failed: {' '.join(map(str, cmd))}\n{r.stdout}\n{r.stderr}")
    return r.stdout


# ---------------------------------------------------------------- the references
def quat_matrix(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


class Source:
    """A sequence's truth or a reconstruction, exported; the references in Blender's frame."""

    def __init__(self, binary, folder, out, label, c):
        self.label, self.folder, self.out = label, folder, out
        manifest = "sequence.json" if os.path.isfile(f"{folder}/sequence.json") else "reconstruction.json"
        m = json.load(open(f"{folder}/{manifest}"))
        self.fps, self.frames, self.k = m["fps"], m["frame_count"], m["intrinsics"]
        self.ground_truth = manifest == "sequence.json"
        self.to_blender = Y_UP_TO_BLENDER @ c
        self.points = {}
        for fmt in ("glb", "usda", "bvh"):
            text = run([binary, "export", folder, "--out", f"{out}/{label}.{fmt}"])
            self.points[fmt] = int(re.search(r"(\d+) points", text).group(1))
        run([binary, "export", folder, "--out", f"{out}/{label}_bodies.npz"])
        run([binary, "export", folder, "--out", f"{out}/{label}.tum"])
        self.cameras = np.array([list(map(float, l.split())) for l in open(f"{out}/{label}.tum")
                                 if l.strip() and not l.startswith("#")])
        self.tracks = {}
        for name in sorted(os.listdir(out)):
            if name.startswith(f"{label}_bodies") and name.endswith(".npz"):
                t = dict(np.load(f"{out}/{name}"))
                self.tracks[int(t["track_id"])] = t
        check(self.tracks, f"{label}: no bodies exported")

    def posed(self, model, track, frame):
        """(vertices, joints) of the reference LBS in Blender's frame, or None where absent."""
        t = self.tracks[track]
        ids = list(t["frame_ids"])
        if frame not in ids:
            return None
        i = ids.index(frame)
        pose = np.concatenate([t["global_orient"][i], t["body_pose"][i]])
        v, j = lbs(model, t["betas"].mean(axis=0), pose, t["transl"][i], False)
        return v @ self.to_blender.T, j @ self.to_blender.T

    def opencv_pixel(self, frame, p_world):
        row = self.cameras[frame]
        pc = quat_matrix(row[4:8]).T @ (p_world - row[1:4])
        k = self.k
        return np.array([k["fx"] * pc[0] / pc[2] + k["cx"], k["fy"] * pc[1] / pc[2] + k["cy"]])

    def pelvis_pixel(self, model, track, frame):
        """Where the track's pelvis projects in `frame` (OpenCV pixels), or None where absent."""
        ref = self.posed(model, track, frame)
        if ref is None:
            return None
        return self.opencv_pixel(frame, np.linalg.solve(self.to_blender, ref[1][0]))

    def check_frames(self):
        return (0, self.frames // 2 + 3, self.frames - 1)


# ---------------------------------------------------------------- Blender
def open_in_blender(script, argv=()):
    """Runs an export's import script in this process, as `python script.py` would."""
    saved = sys.argv
    sys.argv = [script, *argv]
    try:
        runpy.run_path(script, run_name="__main__")
    finally:
        sys.argv = saved


def track_of(obj):
    while obj is not None:
        m = re.match(r"person_(\d+)", obj.name)
        if m:
            return int(m.group(1))
        obj = obj.parent
    return None


def skinned_meshes():
    return {track_of(o): o for o in bpy.data.objects
            if o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers)}


def armatures():
    return {track_of(o): o for o in bpy.data.objects if o.type == "ARMATURE"}


def world_vertices(obj):
    dg = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(dg)
    mesh = ev.to_mesh()
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    m = np.array(ev.matrix_world)
    ev.to_mesh_clear()
    co = co.reshape(-1, 3)
    return co @ m[:3, :3].T + m[:3, 3]


def joint_positions(arm, names):
    m = np.array(arm.matrix_world)
    out = []
    for n in names:
        b = arm.pose.bones.get(n)
        check(b is not None, f"{arm.name}: no bone {n!r} (bones: {[b.name for b in arm.pose.bones][:5]}...)")
        out.append(m[:3, :3] @ np.array(b.head) + m[:3, 3])
    return np.array(out)


def bone_names(track, kind):
    """The 24 joints' bone names as each importer names them, in SMPL's order: glTF and FBX keep
    the node names `person_NN_<joint>`, USD (its last path element) and BVH the joint's own."""
    if kind in ("glb", "fbx"):
        return [f"person_{track:02d}_{j}" for j in JOINT_NAMES]
    return JOINT_NAMES


JOINT_NAMES = ["pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
               "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
               "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
               "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand"]


def check_scene(src, kind, model, worst, expect_camera=True):
    """What Blender shows after the script ran, against `src`'s references."""
    scene = bpy.context.scene
    fps = scene.render.fps / scene.render.fps_base
    check(abs(fps - src.fps) < 1e-6, f"{src.label}.{kind}: Blender plays at {fps:g} fps, the source is {src.fps:g}")
    check((scene.frame_start, scene.frame_end) == (0, src.frames - 1),
          f"{src.label}.{kind}: frame range {scene.frame_start}-{scene.frame_end}, exported 0-{src.frames - 1}")
    arms = armatures()
    check(sorted(k for k in arms if k is not None) == sorted(src.tracks) and len(arms) == len(src.tracks),
          f"{src.label}.{kind}: armatures {sorted(o.name for o in arms.values())} for tracks {sorted(src.tracks)}")
    meshes = skinned_meshes() if kind != "bvh" else {}
    if kind != "bvh":
        check(sorted(meshes) == sorted(src.tracks), f"{src.label}.{kind}: skinned meshes {sorted(meshes)}")
    for t, arm in arms.items():
        check(len(arm.data.bones) == 24, f"{src.label}.{kind}: {arm.name} has {len(arm.data.bones)} bones, not 24")
        if kind == "bvh":
            ad = arm.animation_data
            check(ad is not None and ad.action is not None, f"{arm.name}: no animation")
            keys = {len(fc.keyframe_points) for fc in ad.action.fcurves}
            check(keys == {src.frames}, f"{src.label}.bvh {arm.name}: {keys} keys per channel for {src.frames} frames")
    for k in src.check_frames():
        scene.frame_set(k)
        for t in src.tracks:
            ref = src.posed(model, t, k)
            if ref is None:
                continue
            verts, joints = ref
            if kind != "bvh":
                err = np.linalg.norm(world_vertices(meshes[t]) - verts, axis=1).max()
                worst[f"{kind} vertices"] = max(worst.get(f"{kind} vertices", 0.0), err)
                check(err < TOL_M, f"{src.label}.{kind} person_{t:02d} frame {k}: vertices {err * 1e3:.3f} mm from the reference LBS")
            got = joint_positions(arms[t], bone_names(t, kind))
            dist = np.linalg.norm(got - joints, axis=1)
            err, j = dist.max(), int(np.argmax(dist))
            worst[f"{kind} joints"] = max(worst.get(f"{kind} joints", 0.0), err)
            check(err < TOL_M, f"{src.label}.{kind} person_{t:02d} frame {k}: joints {err * 1e3:.3f} mm from the reference LBS "
                               f"(joint {JOINT_NAMES[j]}: {got[j]} vs {joints[j]})")
        if expect_camera:
            cam = scene.camera
            check(cam is not None, f"{src.label}.{kind}: no scene camera")
            t0 = next(iter(src.tracks))
            ref = src.posed(model, t0, k)
            if ref is not None:
                p_blender = ref[1][0]
                p_world = np.linalg.solve(src.to_blender, p_blender)
                want = src.opencv_pixel(k, p_world)
                ndc = world_to_camera_view(scene, cam, Vector(p_blender.tolist()))
                got = np.array([ndc.x * src.k["width"] - 0.5, (1 - ndc.y) * src.k["height"] - 0.5])
                err = np.abs(got - want).max()
                worst["camera px"] = max(worst.get("camera px", 0.0), err)
                check(err < TOL_PX, f"{src.label}.{kind} frame {k}: the pelvis projects to {got}, OpenCV says {want}")
    if kind in ("glb", "usda"):
        cloud = [o for o in bpy.data.objects if o.name.lower().replace("_", "") == "scenecloud"]
        check(len(cloud) == 1, f"{src.label}.{kind}: no cloud object")
        data = cloud[0].data
        n = len(data.vertices) if cloud[0].type == "MESH" else len(data.points)
        check(n == src.points[kind], f"{src.label}.{kind}: cloud of {n} points, {src.points[kind]} exported")
        if src.ground_truth and kind == "glb" and n:
            z = np.empty(n * 3)
            data.vertices.foreach_get("co", z)
            m = np.array(cloud[0].matrix_world)
            z = (z.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3])[:, 2]
            floor = np.percentile(z, 1)
            worst["floor m"] = max(worst.get("floor m", 0.0), abs(floor))
            check(abs(floor) < 0.01, f"{src.label}.{kind}: the cloud's floor (1st percentile of z) is at {floor:.3f} m, not 0")


def bvh_matches_gltf(src, model):
    """The BVH armatures' joints against the glb's in one Blender scene, at the check frames."""
    open_in_blender(f"{src.out}/{src.label}.glb.blender.py")
    glb = {}
    for k in src.check_frames():
        bpy.context.scene.frame_set(k)
        for t, arm in armatures().items():
            glb[t, k] = joint_positions(arm, bone_names(t, "glb"))
    open_in_blender(f"{src.out}/{src.label}.bvh.blender.py")
    worst = 0.0
    for k in src.check_frames():
        bpy.context.scene.frame_set(k)
        for t, arm in armatures().items():
            if src.posed(model, t, k) is None:
                continue
            d = np.linalg.norm(joint_positions(arm, bone_names(t, "bvh")) - glb[t, k], axis=1).max()
            worst = max(worst, d)
            check(d < TOL_M, f"{src.label}: BVH person_{t:02d} frame {k} is {d * 1e3:.3f} mm from the glTF's joints")
    return worst


def check_fbx(src, model, worst, bpy_python):
    fbx = f"{src.out}/{src.label}.fbx"
    run([bpy_python, f"{src.out}/{src.label}.glb.blender.py", "--fbx", fbx])
    check(os.path.isfile(fbx), f"{fbx} was not written")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = round(src.fps), round(src.fps) / src.fps
    scene.frame_start, scene.frame_end = 0, src.frames - 1
    # FBX holds the camera's film, not the render size: set it as a user would.
    scene.render.resolution_x, scene.render.resolution_y = src.k["width"], src.k["height"]
    bpy.ops.import_scene.fbx(filepath=fbx, anim_offset=0.0, automatic_bone_orientation=False,
                             ignore_leaf_bones=False)
    cams = [o for o in bpy.data.objects if o.type == "CAMERA"]
    check(len(cams) == 1, f"{fbx}: {len(cams)} cameras")
    scene.camera = cams[0]
    check_scene(src, "fbx", model, worst)
    return os.path.getsize(fbx)


def plant(path, pattern, replacement):
    text = open(path).read()
    bad = re.sub(pattern, replacement, text, count=1, flags=re.S)
    check(bad != text, f"planting a defect in {path} changed nothing")
    out = path.replace(".blender.py", ".bad.blender.py") if path.endswith(".blender.py") else path
    open(out, "w").write(bad)
    return out


def expect_failure(what, fn):
    try:
        fn()
    except CheckFailed as e:
        print(f"planted defect caught: {what}: {e}")
        return
    sys.exit(f"the checks did not catch a planted defect: {what}")


def true_person_of(src, truth, model):
    """Each reconstructed track's true person: the one whose pelvis projects nearest to its pelvis,
    on average over the frames both have (the simulated priors' ids are a tracker's, not the true
    person indices), each true person taken once."""
    pairs = []
    for t in src.tracks:
        for g in truth.tracks:
            d = [np.linalg.norm(a - b) for k in range(src.frames)
                 if (a := src.pelvis_pixel(model, t, k)) is not None
                 and (b := truth.pelvis_pixel(model, g, k)) is not None]
            if len(d) >= 3:
                pairs.append((float(np.mean(d)), t, g))
    out = {}
    for _, t, g in sorted(pairs):
        if t not in out and g not in out.values():
            out[t] = g
    return out


def recon_floor(src, truth, model, worst):
    """The reconstruction opened again (its glb's script) against the truth it was made from: over
    the checked frames where a track's true person's lowest vertex is within 2 cm of the floor,
    that track's skinned mesh in Blender has its lowest vertex within 5 cm of z = 0 (the median:
    single frames jitter with the bodies' depth)."""
    open_in_blender(f"{src.out}/{src.label}.glb.blender.py")
    meshes = skinned_meshes()
    person = true_person_of(src, truth, model)
    heights = {}
    for k in range(0, src.frames, 3):
        bpy.context.scene.frame_set(k)
        for t in src.tracks:
            ref = truth.posed(model, person[t], k) if t in person else None
            if ref is None or ref[0][:, 2].min() > 0.02 or t not in meshes:
                continue
            heights.setdefault(t, []).append(abs(world_vertices(meshes[t])[:, 2].min()))
    check(heights, f"{src.label}: no frame with a person on the true floor")
    for t, h in heights.items():
        check(np.median(h) < 0.05, f"{src.label}.glb person_{t:02d}: lowest vertex {np.median(h):.3f} m from z = 0 (median of {len(h)} frames)")
    median = max(np.median(h) for h in heights.values())
    worst["recon floor m"] = max(worst.get("recon floor m", 0.0), median)
    return f"floor at z = 0 (each person's lowest vertex within {median * 100:.1f} cm, median over the frames the true person stands)"


def main():
    binary = sys.argv[1]
    model = {k: v for k, v in np.load("assets/body/anny_smpl24.npz").items()}
    model = {k: (v.astype(np.float64) if v.dtype.kind == "f" else v) for k, v in model.items()}
    bpy_python = sys.executable
    worst = {}
    with tempfile.TemporaryDirectory() as d:
        sources = []
        for scen in SCENARIOS:
            seq = f"{d}/{scen}"
            run([binary, "synth", "--scenario", scen, "--frames", str(FRAMES), "--size", "160x120", "--out", seq])
            sources.append(Source(binary, seq, d, scen, C_GROUND_TRUTH))
        run([binary, "run", f"{d}/{SCENARIOS[0]}", "--out", f"{d}/recon"])
        world = json.load(open(f"{d}/recon/stages/place/world.json"))
        check(world["frame"] == "gravity", f"recon: no floor found ({world['note']})")
        sources.append(Source(binary, f"{d}/recon", d, "recon", C_RECONSTRUCTION))

        bvh_worst = 0.0
        for src in sources:
            for kind in ("glb", "usda", "bvh"):
                open_in_blender(f"{d}/{src.label}.{kind}.blender.py")
                check_scene(src, kind, model, worst, expect_camera=kind != "bvh")
            bvh_worst = max(bvh_worst, bvh_matches_gltf(src, model))
            floor = "floor at z = 0" if src.ground_truth else recon_floor(src, sources[0], model, worst)
            print(f"{src.label}: glb, usda, bvh open in Blender {bpy.app.version_string}: {len(src.tracks)} armatures, "
                  f"{src.fps:g} fps, frames 0-{src.frames - 1}, vertices and joints within 1 mm at {src.check_frames()}, "
                  f"camera within {TOL_PX} px, {floor}")
        crowd = next((s for s in sources if s.label == "crowd"), sources[0])
        fbx_bytes = check_fbx(crowd, model, worst, bpy_python)
        recon = next(s for s in sources if s.label == "recon")
        check_fbx(recon, model, worst, bpy_python)
        print(f"fbx: crowd ({len(crowd.tracks)} tracks, {fbx_bytes / 2**20:.1f} MiB) and recon written through the "
              f"script and imported again: vertices and joints within 1 mm, camera within {TOL_PX} px")

        # Planted defects.
        def bvh_offset():
            bvh = sorted(f for f in os.listdir(d) if f.startswith(crowd.label) and f.endswith(".bvh"))[0]
            plant(f"{d}/{bvh}", r"(JOINT left_knee\s*\{\s*OFFSET \S+ )(\S+)", lambda m: m.group(1) + f"{float(m.group(2)) - 0.02:.6f}")
            open_in_blender(f"{d}/{crowd.label}.bvh.blender.py")
            check_scene(crowd, "bvh", model, {}, expect_camera=False)
        expect_failure("a BVH joint offset 2 cm off", bvh_offset)

        def wrong_fps():
            bad = plant(f"{d}/{sources[0].label}.glb.blender.py", r'(\\"fps\\": )30\.0', r"\g<1>25.0")
            open_in_blender(bad)
            check_scene(sources[0], "glb", model, {})
        expect_failure("a script that sets 25 fps for a 30 fps export", wrong_fps)

        def wrong_timing():
            # The right rate set after the import: the glTF's keys land on 25 fps frames.
            bad = plant(f"{d}/{sources[0].label}.glb.blender.py", r'(\\"fps\\": )30\.0', r"\g<1>25.0")
            open_in_blender(bad)
            scene = bpy.context.scene
            scene.render.fps, scene.render.fps_base = 30, 1.0
            check_scene(sources[0], "glb", model, {})
        expect_failure("glTF keys read at the wrong rate", wrong_timing)

    print("dcc: " + ", ".join(f"{k} max {v * 1e3:.4f} mm" if k.endswith("joints") or k.endswith("vertices") or k == "floor m"
                              else f"{k} max {v:.2e}" for k, v in sorted(worst.items()))
          + f"; BVH vs glTF joints max {bvh_worst * 1e3:.4f} mm; planted defects caught")


if __name__ == "__main__":
    main()
