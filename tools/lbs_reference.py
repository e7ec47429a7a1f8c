#!/usr/bin/env python3
"""Independent numpy reference for SMPL linear blend skinning; writes the golden fixtures that
tests/body.rs holds the Rust implementation against (to 1e-5 m):

  tests/fixtures/tiny_smpl.npz    a small random SMPL-format model WITH pose correctives (posedirs)
  tests/fixtures/lbs_golden.npz   posed vertices/joints of the bundled model and of the tiny model

The reference follows the SMPL paper / smplx's `lbs()` directly (Rodrigues, kinematic chain,
pose feature R - I, A_k = G_k with the rest joint removed); it shares no code with src/body.
Run: python3 tools/lbs_reference.py  (numpy only)
"""
import numpy as np

PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]


def rodrigues(r):
    theta = np.linalg.norm(r)
    if theta < 1e-12:
        return np.eye(3)
    k = r / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def lbs(model, betas, pose, transl, correctives):
    v_template, shapedirs, jreg, weights = model["v_template"], model["shapedirs"], model["J_regressor"], model["weights"]
    nb = min(len(betas), shapedirs.shape[2])
    v_shaped = v_template + shapedirs[:, :, :nb] @ betas[:nb]
    joints = jreg @ v_shaped
    rots = np.stack([rodrigues(p) for p in pose.reshape(-1, 3)])
    if correctives and "posedirs" in model:
        feature = (rots[1:] - np.eye(3)).reshape(-1)
        v_shaped = v_shaped + model["posedirs"] @ feature
    g = np.zeros((24, 4, 4))
    for j in range(24):
        local = np.eye(4)
        local[:3, :3] = rots[j]
        local[:3, 3] = joints[j] - (joints[PARENTS[j]] if j > 0 else 0)
        g[j] = local if j == 0 else g[PARENTS[j]] @ local
    a = g.copy()
    a[:, :3, 3] -= np.einsum("jab,jb->ja", g[:, :3, :3], joints)
    t = np.einsum("vj,jab->vab", weights, a)
    verts = np.einsum("vab,vb->va", t[:, :3, :3], v_shaped) + t[:, :3, 3] + transl
    return verts, g[:, :3, 3] + transl


def cases(rng):
    walk = np.zeros((24, 3))
    walk[0] = [0.1, 0.4, 0.05]          # pelvis
    walk[1] = [-0.5, 0, 0.05]           # left hip forward
    walk[2] = [0.4, 0, -0.05]           # right hip back
    walk[4] = [0.3, 0, 0]               # left knee
    walk[5] = [0.9, 0, 0]               # right knee bent
    walk[16] = [0, 0, -1.2]             # left shoulder down
    walk[17] = [0, 0, 1.2]              # right shoulder down
    walk[18] = [0, -0.4, 0]             # elbows
    walk[19] = [0, 0.4, 0]
    return [
        (np.zeros(10), np.zeros(72), np.zeros(3)),
        (rng.normal(0, 1, 10), rng.normal(0, 0.3, 72), np.array([0.2, -0.1, 3.0])),
        (np.array([1.5, -1, 0.5, 0, 0, 0.3, 0, 0, 0, -0.2]), walk.reshape(-1), np.array([-1.0, 0.9, 4.0])),
    ]


def tiny_model(rng):
    nv = 60
    v = rng.normal(0, 0.3, (nv, 3))
    w = np.zeros((nv, 24))
    for i in range(nv):
        js = rng.choice(24, 3, replace=False)
        w[i, js] = rng.dirichlet(np.ones(3))
    jreg = np.zeros((24, nv))
    for j in range(24):
        vs = rng.choice(nv, 5, replace=False)
        jreg[j, vs] = rng.dirichlet(np.ones(5))
    return {
        "v_template": v,
        "shapedirs": rng.normal(0, 0.02, (nv, 3, 10)),
        "posedirs": rng.normal(0, 0.01, (nv, 3, 207)),
        "J_regressor": jreg,
        "weights": w,
        "kintree_table": np.array([[4294967295] + PARENTS[1:], list(range(24))], dtype=np.uint32),
        "f": rng.integers(0, nv, (40, 3)).astype(np.uint32),
    }


def main():
    import argparse
    import os
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="tests/fixtures")
    out_dir = ap.parse_args().out
    os.makedirs(out_dir, exist_ok=True)
    rng = np.random.default_rng(7)
    bundled = dict(np.load("assets/body/anny_smpl24.npz"))
    bundled = {k: v.astype(np.float64) if v.dtype.kind == "f" else v for k, v in bundled.items()}
    tiny = tiny_model(rng)
    np.savez_compressed(f"{out_dir}/tiny_smpl.npz", **tiny)
    subset = np.arange(0, bundled["v_template"].shape[0], 37)
    out = {"bundled_vertex_ids": subset}
    for i, (betas, pose, transl) in enumerate(cases(rng)):
        for name, model, correctives in (("bundled", bundled, False), ("tiny", tiny, True), ("tiny_nocorr", tiny, False)):
            verts, joints = lbs(model, betas, pose, transl, correctives)
            out[f"{name}_{i}_vertices"] = verts[subset] if name == "bundled" else verts
            out[f"{name}_{i}_joints"] = joints
        out[f"case_{i}_betas"], out[f"case_{i}_pose"], out[f"case_{i}_transl"] = betas, pose, transl
    np.savez_compressed(f"{out_dir}/lbs_golden.npz", **out)
    print(f"wrote {out_dir}/tiny_smpl.npz and {out_dir}/lbs_golden.npz")


if __name__ == "__main__":
    main()
