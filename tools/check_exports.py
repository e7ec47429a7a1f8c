#!/usr/bin/env python3
"""Checks synchmr's glTF and USD exports with the formats' own tools, on every synthetic scenario:

  1. writes a short synthetic sequence per scenario (`synchmr synth`) and exports its ground truth
     (`synchmr export`) as .glb, .gltf and .usda, and the bodies as .npz;
  2. Khronos glTF-Validator (tools/validate_gltf.mjs): 0 errors and 0 warnings;
  3. usd-core: every registered pxr.UsdValidation validator, 0 errors;
  4. round trip at frames k: the glTF skinned with its own skin and animation (numpy, from the
     file alone), and usd-core's UsdSkel ComputeSkinnedPoints at time k, against an independent
     numpy LBS (tools/lbs_reference.py) of the exported bodies: within 1 mm;
  5. the cameras: a body joint projected through usd-core's Gf.Camera frustum lands on the pixel
     OpenCV gives with the sequence's intrinsics and ground-truth pose (within 0.01 px); through
     the glTF camera (yfov, aspect, node transform) too, up to the principal point's offset from
     the image centre, which a glTF camera cannot express;
  6. a world turned by --up +z, and a `synchmr run` reconstruction (its gravity-aligned world,
     +y up, when the place stage found the floor: stages/place/world.json), pass the same checks,
     and the reconstruction's floor is at height 0: over the frames where a true person has a foot
     on the floor (its true lowest vertex within 2 cm of it), the exported person's lowest vertex
     is within 5 cm of y = 0 (median per person: single frames jitter with the bodies' depth);
  7. the checkers catch a planted defect (so a pass means something).

Usage: python tools/check_exports.py SYNCHMR_BINARY NODE_MODULES_DIR
"""
import json
import os
import struct
import subprocess
import sys
import tempfile

import numpy as np
from pxr import Usd, UsdSkel, UsdValidation

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from lbs_reference import lbs  # noqa: E402

TOL_M = 1e-3
SCENARIOS = ["orbit", "pan", "selfie", "crowd", "long"]


# ---------------------------------------------------------------- glTF, read with numpy alone
COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def read_glb(path):
    data = open(path, "rb").read()
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF" and version == 2 and length == len(data), f"{path}: bad GLB header"
    jlen, jtype = struct.unpack_from("<I4s", data, 12)
    assert jtype == b"JSON"
    doc = json.loads(data[20:20 + jlen])
    off = 20 + jlen
    blen, btype = struct.unpack_from("<I4s", data, off)
    assert btype == b"BIN\0"
    return doc, data[off + 8:off + 8 + blen]


def accessor(doc, bin_, i):
    a = doc["accessors"][i]
    v = doc["bufferViews"][a["bufferView"]]
    dt = np.dtype(COMPONENTS[a["componentType"]])
    n, k = a["count"], SIZES[a["type"]]
    start = v.get("byteOffset", 0) + a.get("byteOffset", 0)
    stride = v.get("byteStride", dt.itemsize * k)
    raw = np.frombuffer(bin_, dtype=np.uint8, count=stride * (n - 1) + dt.itemsize * k, offset=start)
    rows = np.lib.stride_tricks.as_strided(raw, shape=(n, dt.itemsize * k), strides=(stride, 1))
    out = np.ascontiguousarray(rows).view(dt).reshape(n, k)
    if a.get("normalized"):
        out = out.astype(np.float64) / np.iinfo(dt).max
    return out


def quat_matrix(q):
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def sample(doc, bin_, t):
    """Local TRS of every node at time t (the spec's sampling: linear, slerp, step)."""
    trs = [{"t": np.array(n.get("translation", [0, 0, 0]), float), "r": np.array(n.get("rotation", [0, 0, 0, 1]), float),
            "s": np.array(n.get("scale", [1, 1, 1]), float)} for n in doc["nodes"]]
    for anim in doc.get("animations", []):
        for ch in anim["channels"]:
            s = anim["samplers"][ch["sampler"]]
            times = accessor(doc, bin_, s["input"])[:, 0].astype(float)
            vals = accessor(doc, bin_, s["output"]).astype(float)
            i = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1))
            j = min(i + 1, len(times) - 1)
            u = 0.0 if j == i or t <= times[i] else min(1.0, (t - times[i]) / (times[j] - times[i]))
            a, b = vals[i], vals[j]
            if s.get("interpolation", "LINEAR") == "STEP":
                v = a
            elif ch["target"]["path"] == "rotation":
                d = np.dot(a, b)
                b = -b if d < 0 else b
                v = a * (1 - u) + b * u  # at keys u is 0: exact
                v = v / np.linalg.norm(v)
            else:
                v = a * (1 - u) + b * u
            trs[ch["target"]["node"]][{"translation": "t", "rotation": "r", "scale": "s"}[ch["target"]["path"]]] = v
    return trs


def global_matrices(doc, trs):
    parent = {}
    for i, n in enumerate(doc["nodes"]):
        for c in n.get("children", []):
            parent[c] = i
    local = []
    for x in trs:
        m = np.eye(4)
        m[:3, :3] = quat_matrix(x["r"]) * x["s"][None, :]
        m[:3, 3] = x["t"]
        local.append(m)
    out = {}

    def g(i):
        if i not in out:
            out[i] = local[i] if i not in parent else g(parent[i]) @ local[i]
        return out[i]
    return [g(i) for i in range(len(local))]


def gltf_skinned(doc, bin_, t):
    """{mesh node name: skinned vertices} at time t, from the file alone."""
    gm = global_matrices(doc, sample(doc, bin_, t))
    out = {}
    for n in doc["nodes"]:
        if "skin" not in n:
            continue
        skin = doc["skins"][n["skin"]]
        ibm = accessor(doc, bin_, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major
        jm = np.stack([gm[j] @ ibm[k] for k, j in enumerate(skin["joints"])])
        prim = doc["meshes"][n["mesh"]]["primitives"][0]
        p = accessor(doc, bin_, prim["attributes"]["POSITION"]).astype(float)
        jo = accessor(doc, bin_, prim["attributes"]["JOINTS_0"]).astype(int)
        w = accessor(doc, bin_, prim["attributes"]["WEIGHTS_0"]).astype(float)
        ph = np.concatenate([p, np.ones((len(p), 1))], axis=1)
        m = np.einsum("vk,vkij->vij", w, jm[jo])
        out[n["name"]] = np.einsum("vij,vj->vi", m, ph)[:, :3]
    return out


# ---------------------------------------------------------------- USD
def usd_errors(path):
    stage = Usd.Stage.Open(path)
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    return [e for e in errors if e.GetType() == UsdValidation.ValidationErrorType.Error], len(validators)


def usd_skinned(path, time):
    stage = Usd.Stage.Open(path)
    cache = UsdSkel.Cache()
    out = {}
    for prim in stage.Traverse():
        if not prim.IsA(UsdSkel.Root):
            continue
        root = UsdSkel.Root(prim)
        cache.Populate(root, Usd.PrimDefaultPredicate)
        for binding in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate):
            skel_query = cache.GetSkelQuery(binding.GetSkeleton())
            xforms = skel_query.ComputeSkinningTransforms(time)
            for target in binding.GetSkinningTargets():
                points = np.array(target.GetPrim().GetAttribute("points").Get(time), dtype=np.float64)
                from pxr import Vt
                pts = Vt.Vec3fArray.FromNumpy(points.astype(np.float32))
                assert target.ComputeSkinnedPoints(xforms, pts, time), f"{path}: ComputeSkinnedPoints failed"
                out[prim.GetName()] = np.array(pts, dtype=np.float64)
    return out


# ---------------------------------------------------------------- the reference
def reference_vertices(model, track, frame):
    """Independent numpy LBS of the exported bodies, with each track's mean shape."""
    ids = list(track["frame_ids"])
    if frame not in ids:
        return None
    i = ids.index(frame)
    betas = track["betas"].mean(axis=0)
    pose = np.concatenate([track["global_orient"][i], track["body_pose"][i]])
    verts, _ = lbs(model, betas, pose, track["transl"][i], False)
    return verts


def read_tum(path):
    rows = [list(map(float, l.split())) for l in open(path) if l.strip() and not l.startswith("#")]
    return np.array(rows)


def opencv_pixel(seq_json, tum_row, p_world):
    k = seq_json["intrinsics"]
    t, q = tum_row[1:4], tum_row[4:8]
    r = quat_matrix(q)
    pc = r.T @ (p_world - t)
    return np.array([k["fx"] * pc[0] / pc[2] + k["cx"], k["fy"] * pc[1] / pc[2] + k["cy"]])


def gltf_pixel(doc, bin_, t, p, size):
    w, h = size
    gm = global_matrices(doc, sample(doc, bin_, t))
    node = next(i for i, n in enumerate(doc["nodes"]) if "camera" in n)
    cam = doc["cameras"][doc["nodes"][node]["camera"]]["perspective"]
    pc = np.linalg.inv(gm[node]) @ np.append(p, 1.0)
    fy = h / (2 * np.tan(cam["yfov"] / 2))
    fx = fy * cam["aspectRatio"] * h / w
    # glTF camera: x right, y up, looking down -z; pixel centres at half-integers.
    return np.array([w / 2 + fx * pc[0] / -pc[2] - 0.5, h / 2 - fy * pc[1] / -pc[2] - 0.5])


def usd_pixel(path, time, p, size):
    from pxr import Gf, UsdGeom
    w, h = size
    stage = Usd.Stage.Open(path)
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera")).GetCamera(time)
    fr = cam.frustum
    clip = Gf.Vec4d(p[0], p[1], p[2], 1.0) * fr.ComputeViewMatrix() * fr.ComputeProjectionMatrix()
    x, y = clip[0] / clip[3], clip[1] / clip[3]
    return np.array([(x + 1) / 2 * w - 0.5, (1 - y) / 2 * h - 0.5])


def load_tracks(d, prefix):
    """The exported .npz bodies NAME_person_NN.npz (or NAME.npz) keyed by their mesh's name."""
    tracks = {}
    for name in sorted(os.listdir(d)):
        if name.startswith(prefix) and name.endswith(".npz"):
            t = dict(np.load(f"{d}/{name}"))
            tracks[f"person_{int(t['track_id']):02d}"] = t
    assert tracks, f"{prefix}: no bodies exported"
    return tracks


def check_round_trip(label, glb, usda, tracks, model, frames, fps, c, worst):
    """Skinned glTF and USD at `frames` against the reference LBS turned by C, within TOL_M."""
    doc, bin_ = read_glb(glb)
    for k in frames:
        g = gltf_skinned(doc, bin_, k / fps)
        u = usd_skinned(usda, float(k))
        for name, t in tracks.items():
            ref = reference_vertices(model, t, k)
            if ref is None:
                continue
            ref = ref @ c.T
            for fl, got in (("glTF", g[name]), ("USD", u[name])):
                err = np.linalg.norm(got - ref, axis=1).max()
                worst[fl] = max(worst[fl], err)
                assert err < TOL_M, f"{label} {fl} {name} frame {k}: {err * 1000:.3f} mm from the reference LBS"
    return doc, bin_


def check_floor(truth_glb, glb, usda, frames, fps):
    """The reconstruction's floor at y = 0: each person's lowest vertex (glTF and USD) in the frames
    where the true person stands on the true floor (y = 0 in the truth's +y-up world); per frame it
    jitters with the bodies' depth, so each person's median must be within 5 cm."""
    tdoc, tbin = read_glb(truth_glb)
    doc, bin_ = read_glb(glb)
    heights = {}
    for k in frames:
        truth = gltf_skinned(tdoc, tbin, k / fps)
        got = {"glTF": gltf_skinned(doc, bin_, k / fps), "USD": usd_skinned(usda, float(k))}
        for name, v in truth.items():
            if v[:, 1].min() > 0.02:
                continue
            for fmt, meshes in got.items():
                if name in meshes:
                    heights.setdefault((fmt, name), []).append(abs(meshes[name][:, 1].min()))
    assert heights, "no frame with a person on the floor"
    for (fmt, name), h in heights.items():
        assert np.median(h) < 0.05, f"recon {fmt} {name}: lowest vertex {np.median(h):.3f} m from the floor (median over {len(h)} frames)"
    medians = [np.median(h) for h in heights.values()]
    worst = max(max(h) for h in heights.values())
    return (f"recon floor: {len(heights)} (format, person) pairs, the exported lowest vertex's median within "
            f"{max(medians) * 100:.1f} cm of y = 0 in the frames the true person stands (single frames within {worst * 100:.1f} cm)")


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"failed: {' '.join(cmd)}\n{r.stdout}\n{r.stderr}")
    return r.stdout


def main():
    binary, node_modules = sys.argv[1], sys.argv[2]
    model = {k: v for k, v in np.load("assets/body/anny_smpl24.npz").items()}
    model = {k: (v.astype(np.float64) if v.dtype.kind == "f" else v) for k, v in model.items()}
    env = dict(os.environ, NODE_PATH=node_modules)
    with tempfile.TemporaryDirectory() as d:
        worst = {"glTF": 0.0, "USD": 0.0, "camera": 0.0}
        gltf_files = []
        for scen in SCENARIOS:
            seq = f"{d}/{scen}"
            run([binary, "synth", "--scenario", scen, "--frames", "40", "--size", "160x120", "--out", seq])
            for fmt in ("glb", "gltf", "usda"):
                run([binary, "export", seq, "--out", f"{d}/{scen}.{fmt}", "--frusta", "10"])
            gltf_files += [f"{d}/{scen}.glb", f"{d}/{scen}.gltf"]
            run([binary, "export", seq, "--out", f"{d}/{scen}.npz"])
            tracks = load_tracks(d, scen)
            errors, nval = usd_errors(f"{d}/{scen}.usda")
            assert not errors, f"{scen}.usda: " + "; ".join(e.GetMessage() for e in errors)
            fps = 30.0
            doc, bin_ = check_round_trip(scen, f"{d}/{scen}.glb", f"{d}/{scen}.usda", tracks, model, (0, 17, 39), fps, np.eye(3), worst)
            # Cameras: the first body's pelvis (frame k) through each format's camera vs OpenCV.
            seq_json = json.load(open(f"{seq}/sequence.json"))
            size = (seq_json["intrinsics"]["width"], seq_json["intrinsics"]["height"])
            tum = read_tum(f"{seq}/gt/cameras.tum")
            name, t = next(iter(tracks.items()))
            for i, k in enumerate(t["frame_ids"][:40:13]):
                _, joints = lbs(model, t["betas"].mean(axis=0), np.concatenate([t["global_orient"][i * 13], t["body_pose"][i * 13]]), t["transl"][i * 13], False)
                want = opencv_pixel(seq_json, tum[k], joints[0])
                for label, got in (("glTF", gltf_pixel(doc, bin_, k / fps, joints[0], size)), ("USD", usd_pixel(f"{d}/{scen}.usda", float(k), joints[0], size))):
                    # glTF cameras are centred: they are off by the principal point's offset.
                    k_ = seq_json["intrinsics"]
                    shift = np.array([k_["cx"] - (size[0] - 1) / 2, k_["cy"] - (size[1] - 1) / 2]) if label == "glTF" else 0.0
                    err = np.abs(got + shift - want).max()
                    worst["camera"] = max(worst["camera"], err)
                    assert err < 0.01, f"{scen} {label} camera at frame {k}: pixel {got} vs OpenCV {want}"
            print(f"{scen}: {len(tracks)} tracks; USD {nval} validators, 0 errors; round trip at frames 0, 17, 39 within 1 mm; cameras project as OpenCV")
        # A z-up world (--up +z) and a reconstruction before SLAM (camera frame, -y up): the exports
        # are the bodies turned by C.
        seq = f"{d}/orbit"
        run([binary, "run", seq, "--out", f"{d}/recon"])
        world = json.load(open(f"{d}/recon/stages/place/world.json"))
        assert world["frame"] == "gravity", f"recon: no floor found ({world['note']})"
        cases = [("zup", seq, ["--up", "+z"], np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)),
                 ("recon", f"{d}/recon", [], np.eye(3))]
        for label, src, extra, c in cases:
            for fmt in ("glb", "usda"):
                run([binary, "export", src, "--out", f"{d}/{label}.{fmt}", *extra])
            gltf_files.append(f"{d}/{label}.glb")
            run([binary, "export", src, "--out", f"{d}/{label}_bodies.npz"])
            tracks = load_tracks(d, f"{label}_bodies")
            errors, _ = usd_errors(f"{d}/{label}.usda")
            assert not errors, f"{label}.usda: " + "; ".join(e.GetMessage() for e in errors)
            check_round_trip(label, f"{d}/{label}.glb", f"{d}/{label}.usda", tracks, model, (3, 30), 30.0, c, worst)
            print(f"{label}: {len(tracks)} tracks; USD 0 errors; round trip within 1 mm of the reference turned by C")
        print(check_floor(f"{d}/orbit.glb", f"{d}/recon.glb", f"{d}/recon.usda", range(0, 40, 3), 30.0))

        out = subprocess.run(["node", "tools/validate_gltf.mjs", *gltf_files], capture_output=True, text=True, env=env)
        print(out.stdout.strip())
        if out.returncode != 0:
            sys.exit(f"glTF-Validator found errors or warnings:\n{out.stdout}\n{out.stderr}")

        # Planted defects: the same checkers must fail on them.
        bad = open(f"{d}/orbit.usda").read().replace('prepend apiSchemas = ["SkelBindingAPI"]\n        )\n        {\n            uniform token subdivisionScheme', ')\n        {\n            uniform token subdivisionScheme', 1)
        open(f"{d}/bad.usda", "w").write(bad)
        assert usd_errors(f"{d}/bad.usda")[0], "usd-core did not flag a skinned mesh without SkelBindingAPI"
        doc, bin_ = read_glb(f"{d}/orbit.glb")
        doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["max"] = [0.0, 0.0, 0.0]
        text = json.dumps(doc).encode()
        text += b" " * ((4 - len(text) % 4) % 4)
        glb = struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(text) + 8 + len(bin_)) + struct.pack("<I4s", len(text), b"JSON") + text + struct.pack("<I4s", len(bin_), b"BIN\0") + bin_
        open(f"{d}/bad.glb", "wb").write(glb)
        out = subprocess.run(["node", "tools/validate_gltf.mjs", f"{d}/bad.glb"], capture_output=True, text=True, env=env)
        assert out.returncode != 0, "glTF-Validator did not flag a wrong POSITION max"
        print(f"exports: glTF-Validator 0 errors/0 warnings on {len(gltf_files)} files, usd-core 0 errors on {len(SCENARIOS)}; "
              f"round trip max error glTF {worst['glTF'] * 1000:.4f} mm, USD {worst['USD'] * 1000:.4f} mm; "
              f"camera max {worst['camera']:.2e} px; planted defects caught")


if __name__ == "__main__":
    main()
