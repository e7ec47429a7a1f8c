#!/usr/bin/env python3
"""PyTorch reference of the Scene-aware SMPL Denoiser (SynCHMR, CVPR 2024, §3.3.2 and the
supplement's training objectives), with the tensor names and shapes of the `onnx` refinement
backend's contract (docs/MODELS.md). Train it on your data, export it with `--export`, and point
`refine.onnx_model` at the file.

    z0 = FC([q(Φ), q(θ), β, Γ]) + TPE                          (eq. for z^SMPL_{nt,0})
    z1 = D(z0, E(x_scene) + TPE)                               (6-layer transformer decoder)
    Φ1 = P_Φ(z1) ⊗ Φ0,  θ1 = P_θ(z1) ⊗ θ0,  β1 = P_β(z1) + β0,  Γ1 = P_Γ(z1) + Γ0

The module returns the heads' outputs (the residuals); synchmr applies them. Quaternions are
(w, x, y, z). The scene encoder E is a shared per-point MLP with a max-pool per frame (one token
per frame, so that E(x) + TPE is defined as the paper writes it); the paper does not specify E
further. Positions arrive relative to the window's first Γ (synchmr does this).

Losses (supplement, "Training Objectives for SMPL Denoiser"): `losses()` below —
L_Φ = 1 − |q(Φ)·q(Φ*)|, L_θ likewise per joint, L_β = ‖β − β*‖₁, L_Γ = ‖Γ − Γ*‖₁, the adversarial
term L_C = ‖1 − C(θ, β)‖² with an HMR-style factorised discriminator, and the joint velocity and
acceleration terms L_J̇ = |‖J̇‖ − ‖J̇*‖|₁, L_J̈ likewise, with J from a body model you pass in
(e.g. `smplx.SMPL`; not bundled).

Usage:
    python tools/denoiser_reference.py --export OUT.onnx [--width 256 --layers 6 --heads 8]
    python tools/denoiser_reference.py --export OUT.onnx --golden OUT.npz --width 32 --layers 2 --seed 0
(`--golden` also writes random inputs and PyTorch's outputs for them, to compare an ONNX Runtime
integration against.) Needs `torch` (and `onnx` for the export), which synchmr's setup does not
install: PyPI's torch wheel brings gigabytes of CUDA libraries.
"""

import argparse

import torch
from torch import nn

T = 100  # frames per window
J = 23  # body joints (SMPL without the pelvis)
SMPL_FEATURES = 4 + J * 4 + 10 + 3
SCENE_CHANNELS = 7
IDENTITY = (1.0, 0.0, 0.0, 0.0)


class SceneEncoder(nn.Module):
    """E: per-point MLP over (x, y, z, r, g, b, human), max-pooled over each frame's L points."""

    def __init__(self, width):
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(SCENE_CHANNELS, 64), nn.GELU(), nn.Linear(64, 128), nn.GELU(), nn.Linear(128, width)
        )

    def forward(self, scene):  # (B, T, L, 7) -> (B, T, D)
        return self.mlp(scene).amax(dim=2)


class SceneAwareDenoiser(nn.Module):
    def __init__(self, width=256, layers=6, heads=8):
        super().__init__()
        self.embed = nn.Linear(SMPL_FEATURES, width)  # FC, shared over frames
        self.tpe = nn.Parameter(torch.zeros(1, T, width))  # temporal positional embedding, shared
        nn.init.normal_(self.tpe, std=0.02)
        self.scene = SceneEncoder(width)
        layer = nn.TransformerDecoderLayer(width, heads, 4 * width, dropout=0.1, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, layers)
        # Heads: one linear layer each (supplement); zero-initialised so that an untrained
        # model returns the identity residuals and leaves the bodies as they are.
        self.head_orient = nn.Linear(width, 4)
        self.head_pose = nn.Linear(width, J * 4)
        self.head_betas = nn.Linear(width, 10)
        self.head_transl = nn.Linear(width, 3)
        for h in (self.head_orient, self.head_pose, self.head_betas, self.head_transl):
            nn.init.zeros_(h.weight)
            nn.init.zeros_(h.bias)
        self.register_buffer("identity", torch.tensor(IDENTITY))

    def forward(self, smpl, valid, scene):
        """smpl (B, T, 109), valid (B, T) in {0, 1}, scene (B, T, L, 7) -> the four residuals."""
        z0 = self.embed(smpl) + self.tpe
        memory = self.scene(scene) + self.tpe
        # Padding frames neither attend nor are attended to (a large negative additive mask).
        pad = (1.0 - valid) * -1e4
        self_mask = pad[:, None, :].expand(-1, T, -1).repeat_interleave(self.decoder.layers[0].self_attn.num_heads, 0)
        z1 = self.decoder(z0, memory, tgt_mask=self_mask, memory_mask=self_mask)
        b = smpl.shape[0]
        d_orient = self.head_orient(z1) + self.identity
        d_pose = self.head_pose(z1).reshape(b, T, J, 4) + self.identity
        return d_orient, d_pose, self.head_betas(z1), self.head_transl(z1)


# --- training objectives (supplement) ---------------------------------------------------------


def quat_mul(a, b):
    """Hamilton product of (..., 4) wxyz quaternions."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
         aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw), -1)


def apply_residuals(smpl, d_orient, d_pose, d_betas, d_transl):
    """The heads' definitions: what synchmr does with the outputs (for training on the result)."""
    b = smpl.shape[0]
    q_orient = nn.functional.normalize(quat_mul(d_orient, smpl[..., 0:4]), dim=-1)
    q_pose = nn.functional.normalize(quat_mul(d_pose, smpl[..., 4:4 + 4 * J].reshape(b, T, J, 4)), dim=-1)
    return q_orient, q_pose, smpl[..., 96:106] + d_betas, smpl[..., 106:109] + d_transl


def quat_to_matrix(q):
    w, x, y, z = nn.functional.normalize(q, dim=-1).unbind(-1)
    return torch.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), -1).reshape(*q.shape[:-1], 3, 3)


class Discriminator(nn.Module):
    """C(θ, β), HMR-style factorised: per-part rotations (a shared MLP per joint), the whole body
    pose, and the shape, each scored real (1) or fake (0)."""

    def __init__(self):
        super().__init__()
        self.part = nn.Sequential(nn.Linear(9, 32), nn.ReLU(), nn.Linear(32, 32), nn.ReLU())
        self.part_out = nn.Linear(32, 1)
        self.pose_out = nn.Sequential(nn.Linear(32 * J, 1024), nn.ReLU(), nn.Linear(1024, 1))
        self.shape_out = nn.Sequential(nn.Linear(10, 10), nn.ReLU(), nn.Linear(10, 1))

    def forward(self, q_pose, betas):  # (N, J, 4), (N, 10) -> (N, J + 2)
        feat = self.part(quat_to_matrix(q_pose).flatten(-2))
        return torch.cat((self.part_out(feat).squeeze(-1), self.pose_out(feat.flatten(1)), self.shape_out(betas)), -1)


def losses(pred, target, valid, discriminator=None, joints_fn=None, weights=None):
    """The supplement's objectives on valid frames. `pred` and `target` are tuples
    (q_orient (B,T,4), q_pose (B,T,J,4), betas (B,T,10), transl (B,T,3)); `joints_fn(q_orient,
    q_pose, betas, transl) -> (B, T, K, 3)` gives body-model joints for the velocity and
    acceleration terms (skipped when None)."""
    w = {"orient": 1.0, "pose": 1.0, "betas": 1.0, "transl": 1.0, "adv": 0.01, "vel": 1.0, "acc": 1.0}
    w.update(weights or {})
    m = valid[..., None]
    n = m.sum().clamp(min=1)
    out = {
        "orient": ((1 - (pred[0] * target[0]).sum(-1).abs()) * valid).sum() / n,
        "pose": ((1 - (pred[1] * target[1]).sum(-1).abs()).mean(-1) * valid).sum() / n,
        "betas": ((pred[2] - target[2]).abs().sum(-1) * valid).sum() / n,
        "transl": ((pred[3] - target[3]).abs().sum(-1) * valid).sum() / n,
    }
    if discriminator is not None:
        sel = valid.flatten() > 0
        score = discriminator(pred[1].flatten(0, 1)[sel], pred[2].flatten(0, 1)[sel])
        out["adv"] = ((1 - score) ** 2).sum(-1).mean()
    if joints_fn is not None:
        jp, jt = joints_fn(*pred), joints_fn(*target)
        vm = valid[:, 1:] * valid[:, :-1]
        am = valid[:, 2:] * valid[:, 1:-1] * valid[:, :-2]
        vel = lambda j: (j[:, 1:] - j[:, :-1]).norm(dim=-1)
        acc = lambda j: (j[:, 2:] - 2 * j[:, 1:-1] + j[:, :-2]).norm(dim=-1)
        out["vel"] = ((vel(jp) - vel(jt)).abs().mean(-1) * vm).sum() / vm.sum().clamp(min=1)
        out["acc"] = ((acc(jp) - acc(jt)).abs().mean(-1) * am).sum() / am.sum().clamp(min=1)
    out["total"] = sum(w[k] * v for k, v in out.items())
    return out


def export(model, path, points):
    model.eval()
    args = (torch.zeros(1, T, SMPL_FEATURES), torch.ones(1, T), torch.zeros(1, T, points, SCENE_CHANNELS))
    torch.onnx.export(
        model, args, path, opset_version=17, dynamo=False,
        input_names=["smpl", "valid", "scene"],
        output_names=["d_global_orient", "d_body_pose", "d_betas", "d_transl"],
        dynamic_axes={"scene": {2: "L"}},
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--export", required=True, help="write the model as ONNX here")
    ap.add_argument("--weights", help="a state_dict (.pt) to load first; default: random initialisation")
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--layers", type=int, default=6)
    ap.add_argument("--heads", type=int, default=8)
    ap.add_argument("--points", type=int, default=256, help="L used for tracing (the exported L is dynamic)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--golden", help="also write random inputs and this model's outputs (.npz)")
    ap.add_argument("--randomize-heads", action="store_true", help="random (not zero) head weights, so residuals are not the identity")
    a = ap.parse_args()
    torch.manual_seed(a.seed)
    model = SceneAwareDenoiser(a.width, a.layers, a.heads)
    if a.weights:
        model.load_state_dict(torch.load(a.weights, map_location="cpu"))
    if a.randomize_heads:
        for h in (model.head_orient, model.head_pose, model.head_betas, model.head_transl):
            nn.init.normal_(h.weight, std=0.05)
            nn.init.normal_(h.bias, std=0.05)
    model.eval()
    export(model, a.export, a.points)
    if a.golden:
        import numpy as np
        g = torch.Generator().manual_seed(a.seed + 1)
        smpl = torch.randn(1, T, SMPL_FEATURES, generator=g) * 0.3
        valid = torch.ones(1, T)
        valid[:, 80:] = 0
        scene = torch.rand(1, T, 16, SCENE_CHANNELS, generator=g)
        with torch.no_grad():
            outs = model(smpl, valid, scene)
        names = ["d_global_orient", "d_body_pose", "d_betas", "d_transl"]
        np.savez(a.golden, smpl=smpl.numpy(), valid=valid.numpy(), scene=scene.numpy(), **{k: v.numpy() for k, v in zip(names, outs)})
    print(f"wrote {a.export}" + (f" and {a.golden}" if a.golden else ""))


if __name__ == "__main__":
    main()
