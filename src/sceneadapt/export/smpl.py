"""A body on the skeleton: SMPL (or SMPL-X) meshes from the user's body-model ``.npz``.

    sceneadapt export-smpl out/sample00_joints.npy --body-model models/SMPL_NEUTRAL.npz --out body/

Our 22 joints are the first 22 of SMPL's kinematic tree (the T2M skeleton was cut from it,
docs/facts.md §1.2), so the body's pose can be fitted to them: a short batched Adam optimisation in
torch over every frame at once (per-frame joint rotations as axis-angle and a root translation; the
shape ``betas`` optionally shared by all frames), the way MDM's users get a mesh from SMPLify.
Rotations the 22 joints cannot see (twist of the end joints: head, wrists, feet) are pulled gently
toward rest. Only the kinematic chain enters the fit; the mesh is skinned once at the end (linear
blend skinning with the model's pose correctives).

The body model is read from its ``.npz`` form with ``allow_pickle=False`` (a ``.pkl`` is never
unpickled): ``v_template (V, 3)``, ``shapedirs (V, 3, S)``, ``posedirs (V, 3, 9(J-1))``,
``J_regressor (J, V)``, ``weights (V, J)``, ``kintree_table (2, J)``, ``f (F, 3)`` (docs/facts.md,
"Body models"). Output: one ``.obj`` per frame (``frame0000.obj``...) and ``smpl_params.npz``
(``poses (T, J, 3)`` axis-angle, ``trans (T, 3)``, ``betas (S,)``, ``joint_error (T,)`` metres).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import roma
import torch
from torch import Tensor

from sceneadapt.errors import InputError

NUM_FITTED = 22
KEYS = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")


@dataclass
class BodyModel:
    """An SMPL-family body model (float32 torch tensors; ``parents[0] = -1``)."""

    v_template: Tensor  # (V, 3)
    shapedirs: Tensor  # (V, 3, S)
    posedirs: Tensor  # (V, 3, 9 (J - 1))
    J_regressor: Tensor  # (J, V)
    weights: Tensor  # (V, J)
    parents: list[int]
    faces: np.ndarray  # (F, 3) int

    @classmethod
    def from_npz(cls, path: str | os.PathLike) -> "BodyModel":
        path = Path(path)
        if path.suffix.lower() == ".pkl":
            raise InputError(path, "body models are read from .npz only (a .pkl would need unpickling); "
                                   "convert it once with numpy in a trusted Python process")
        if not path.is_file():
            raise InputError(path, "body model not found")
        try:
            z = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise InputError(path, f"not a readable .npz ({e})") from None
        with z:
            missing = [k for k in KEYS if k not in z.files]
            if missing:
                raise InputError(path, f"not an SMPL-family .npz: lacks {missing}")
            try:
                arr = {k: np.asarray(z[k]) for k in KEYS}
            except ValueError as e:
                raise InputError(path, f"holds pickled entries, which are refused ({e})") from None
        J = arr["kintree_table"].shape[1]
        V = arr["v_template"].shape[0]
        shapes = {"v_template": (V, 3), "J_regressor": (J, V), "weights": (V, J), "posedirs": (V, 3, 9 * (J - 1))}
        for k, want in shapes.items():
            if arr[k].shape != want:
                raise InputError(path, f"{k} has shape {arr[k].shape}, expected {want}")
        if J < NUM_FITTED or arr["shapedirs"].shape[:2] != (V, 3):
            raise InputError(path, f"{J} joints / shapedirs {arr['shapedirs'].shape}: not an SMPL-family model")
        parents = [int(p) for p in arr["kintree_table"][0]]
        parents[0] = -1
        if any(not 0 <= parents[j] < j for j in range(1, J)):
            raise InputError(path, "kintree_table is not a tree listed parents-first")
        t = {k: torch.as_tensor(arr[k].astype(np.float32)) for k in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights")}
        return cls(parents=parents, faces=arr["f"].astype(np.int64), **t)

    @property
    def num_joints(self) -> int:
        return len(self.parents)

    def rest_joints(self, betas: Tensor) -> tuple[Tensor, Tensor]:
        """``(v_shaped (V, 3), J (J, 3))`` for shape ``betas (S',)`` (S' <= S)."""
        v = self.v_template + self.shapedirs[..., : betas.shape[0]] @ betas
        return v, self.J_regressor @ v

    def chain(self, rotmats: Tensor, rest: Tensor, trans: Tensor) -> tuple[Tensor, Tensor]:
        """Forward kinematics. rotmats: ``(T, J, 3, 3)`` local; rest: ``(J, 3)``; trans: ``(T, 3)``.
        Returns world joint positions ``(T, J, 3)`` and world transforms ``(T, J, 4, 4)``."""
        T, J = rotmats.shape[:2]
        rel = rest.clone()
        rel[1:] = rest[1:] - rest[self.parents[1:]]
        local = torch.zeros(T, J, 4, 4, dtype=rotmats.dtype)
        local[..., :3, :3] = rotmats
        local[..., :3, 3] = rel
        local[..., 3, 3] = 1.0
        world = [local[:, 0]]
        for j in range(1, J):
            world.append(world[self.parents[j]] @ local[:, j])
        G = torch.stack(world, 1)
        G = G.clone()
        G[:, :, :3, 3] = G[:, :, :3, 3] + trans[:, None]
        return G[:, :, :3, 3], G

    def vertices(self, poses: Tensor, betas: Tensor, trans: Tensor) -> Tensor:
        """Skinned vertices ``(T, V, 3)`` for axis-angle ``poses (T, J, 3)``, ``betas``, ``trans (T, 3)``."""
        R = roma.rotvec_to_rotmat(poses)
        v_shaped, rest = self.rest_joints(betas)
        eye = torch.eye(3, dtype=R.dtype)
        v_posed = v_shaped + torch.einsum("vcp,tp->tvc", self.posedirs, (R[:, 1:] - eye).reshape(len(R), -1))
        _, G = self.chain(R, rest, trans)
        # skinning transforms: world transform with the rest joint position taken off
        A = G.clone()
        A[..., :3, 3] = G[..., :3, 3] - (G[..., :3, :3] @ rest[None, :, :, None])[..., 0]
        M = torch.einsum("vj,tjab->tvab", self.weights, A)
        return (M[..., :3, :3] @ v_posed[..., None])[..., 0] + M[..., :3, 3]


def fit_smpl(joints: Tensor | np.ndarray, body: BodyModel, *, steps: int = 200, lr: float = 0.01,
             fit_betas: bool = False, betas: Tensor | None = None, twist_weight: float = 1e-4,
             progress: bool = False) -> dict[str, Tensor]:
    """Fit the body's pose to our joints ``(T, 22, 3)`` (metres, Y up).

    Returns ``poses (T, J, 3)`` axis-angle (joints past 22 stay at rest), ``trans (T, 3)``,
    ``betas (S,)`` and ``joint_error (T,)`` (mean joint distance per frame, metres).
    """
    target = torch.as_tensor(np.asarray(joints), dtype=torch.float32)
    if target.ndim != 3 or target.shape[1:] != (NUM_FITTED, 3) or not torch.isfinite(target).all():
        raise InputError("joints", f"expected finite (T, 22, 3) joints, got {tuple(target.shape)}")
    T, J = target.shape[0], body.num_joints
    S = body.shapedirs.shape[-1]
    beta = torch.zeros(S) if betas is None else torch.as_tensor(betas, dtype=torch.float32).reshape(S).clone()
    if fit_betas:  # bone lengths do not depend on the pose: fit the shape to them first
        beta = _fit_bone_lengths(target, body, beta)
    beta.requires_grad_(fit_betas)
    _, rest = body.rest_joints(beta.detach())
    rotvec = ik_init(target, rest[:NUM_FITTED], body.parents[:NUM_FITTED]).requires_grad_(True)
    trans = (target[:, 0] - rest[0]).clone().requires_grad_(True)
    params = [rotvec, trans] + ([beta] if fit_betas else [])
    opt = torch.optim.Adam(params, lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps, eta_min=lr * 0.02)
    # twist of the leaf joints (head 15, feet 10/11, wrists 20/21) is invisible in joint positions:
    # keep them near the IK guess
    leaves = [j for j in range(NUM_FITTED) if j not in body.parents[:NUM_FITTED]]
    guess = rotvec.detach().clone()
    bar = _bar(steps, progress)
    for _ in range(steps):
        opt.zero_grad()
        posed = _fitted_joints(body, rotvec, beta, trans, J)
        loss = (posed - target).square().sum(-1).mean() + twist_weight * (rotvec - guess)[:, leaves].square().sum(-1).mean()
        if fit_betas:
            loss = loss + 1e-7 * beta.square().sum()  # a weak prior: the data term is in m² (~1e-4 at 1 cm)
        loss.backward()
        opt.step()
        sched.step()
        bar.update(1)
    bar.close()
    with torch.no_grad():
        posed = _fitted_joints(body, rotvec, beta, trans, J)
        poses = torch.zeros(T, J, 3)
        poses[:, :NUM_FITTED] = rotvec
    return {"poses": poses, "trans": trans.detach(), "betas": beta.detach(),
            "joint_error": (posed - target).norm(dim=-1).mean(-1)}


def _fit_bone_lengths(target: Tensor, body: BodyModel, beta: Tensor, steps: int = 300) -> Tensor:
    """Betas whose rest bone lengths match the clip's mean bone lengths (least squares, Adam)."""
    parents = torch.tensor(body.parents[1:NUM_FITTED])
    kids = torch.arange(1, NUM_FITTED)
    want = (target[:, kids] - target[:, parents]).norm(dim=-1).mean(0)
    beta = beta.clone().requires_grad_(True)
    opt = torch.optim.Adam([beta], lr=0.1)
    for _ in range(steps):
        opt.zero_grad()
        rest = body.rest_joints(beta)[1]
        loss = ((rest[kids] - rest[parents]).norm(dim=-1) - want).square().sum() + 1e-7 * beta.square().sum()
        loss.backward()
        opt.step()
    return beta.detach()


def ik_init(target: Tensor, rest: Tensor, parents: list[int]) -> Tensor:
    """Local axis-angle rotations ``(T, 22, 3)`` that turn the rest skeleton ``rest (22, 3)`` onto
    ``target (T, 22, 3)`` bone by bone (exact when the bone lengths agree)."""
    T, n = target.shape[:2]
    children = [[c for c in range(n) if parents[c] == j] for j in range(n)]
    world: list[Tensor] = []
    local = torch.zeros(T, n, 3)
    eye = torch.eye(3).expand(T, 3, 3)
    for j in range(n):
        parent_r = world[parents[j]] if j else eye
        kids = children[j]
        if not kids:
            rw = parent_r
        elif len(kids) == 1:
            c = kids[0]
            current = parent_r @ (rest[c] - rest[j])
            rw = _smallest_turn(current, target[:, c] - target[:, j]) @ parent_r
        else:
            rest_bones = (rest[kids] - rest[j]).expand(T, -1, -1)
            rw = roma.rigid_vectors_registration(rest_bones, target[:, kids] - target[:, j][:, None])
        world.append(rw)
        local[:, j] = roma.rotmat_to_rotvec(parent_r.transpose(-1, -2) @ rw)
    return local


def _smallest_turn(a: Tensor, b: Tensor) -> Tensor:
    """``(T, 3, 3)`` rotations taking the directions of ``a (T, 3)`` to those of ``b (T, 3)`` about ``a x b``."""
    a = a / a.norm(dim=-1, keepdim=True).clamp(min=1e-9)
    b = b / b.norm(dim=-1, keepdim=True).clamp(min=1e-9)
    axis = torch.linalg.cross(a, b)
    sin, cos = axis.norm(dim=-1, keepdim=True), (a * b).sum(-1, keepdim=True)
    return roma.rotvec_to_rotmat(axis / sin.clamp(min=1e-9) * torch.atan2(sin, cos))


def _fitted_joints(body: BodyModel, rotvec: Tensor, beta: Tensor, trans: Tensor, J: int) -> Tensor:
    T = rotvec.shape[0]
    R = torch.eye(3).repeat(T, J, 1, 1)
    R = torch.cat([roma.rotvec_to_rotmat(rotvec), R[:, NUM_FITTED:]], 1)
    _, rest = body.rest_joints(beta)
    return body.chain(R, rest, trans)[0][:, :NUM_FITTED]


def _bar(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc="fitting SMPL", unit="step", disable=not enabled, leave=False)


def write_smpl_sequence(out: str | os.PathLike, body: BodyModel, fit: dict[str, Tensor]) -> list[Path]:
    """One ``.obj`` per frame plus ``smpl_params.npz`` in ``out``; returns the mesh paths."""
    import trimesh

    from sceneadapt.io import atomic_write

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with torch.no_grad():
        verts = body.vertices(fit["poses"], fit["betas"], fit["trans"]).numpy()
    paths = []
    for t, v in enumerate(verts):
        path = out / f"frame{t:04d}.obj"
        with atomic_write(path, "w") as f:
            f.write(trimesh.exchange.obj.export_obj(trimesh.Trimesh(v, body.faces, process=False), include_normals=False))
        paths.append(path)
    with atomic_write(out / "smpl_params.npz") as f:
        np.savez(f, **{k: v.numpy() for k, v in fit.items()})
    return paths


