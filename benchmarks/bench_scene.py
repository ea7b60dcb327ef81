"""Scene toolkit benchmark: SDF query throughput (vs trimesh exact signed distance), voxelisation and
EDT time for a TRUMANS-size room at 2 cm, local grid extraction.

    python benchmarks/bench_scene.py [--size small|full] [--device cpu|cuda]

Prints a markdown table. The trimesh baseline runs on a subset of the same points in the same
process and is extrapolated per point (it is ~10^4 points/s).
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

import numpy as np
import torch
import trimesh

from sceneadapt.scene import TRUMANS_LAYOUT, SDFGrid, local_grid, voxelize


def box(extents, centre, yaw: float = 0.0) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_transform(trimesh.transformations.rotation_matrix(yaw, (0, 1, 0)))
    m.apply_translation(centre)
    return m


def trumans_size_room(seed: int = 0) -> tuple[list[trimesh.Trimesh], list[trimesh.Trimesh]]:
    """A 6 x 2 x 8 m room (four walls; the floor is y = 0, the grid's lower face, as in TRUMANS)
    with 16 pieces of furniture and two pillars.
    Returns the parts (sofas as open shells) and the same parts closed (for the exact baseline)."""
    rng = np.random.default_rng(seed)
    parts = [
        box((0.1, 2.0, 8.0), (-2.95, 1.0, 0)),
        box((0.1, 2.0, 8.0), (2.95, 1.0, 0)),
        box((6.0, 2.0, 0.1), (0, 1.0, -3.95)),
        box((6.0, 2.0, 0.1), (0, 1.0, 3.95)),
    ]
    for _ in range(8):  # tables / shelves / beds as boxes, rotated
        ext = rng.uniform([0.4, 0.4, 0.4], [1.8, 1.2, 2.0])
        parts.append(box(ext, (rng.uniform(-2, 2), ext[1] / 2, rng.uniform(-3, 3)), rng.uniform(0, np.pi)))
    for _ in range(4):  # tables with legs (overlapping parts)
        cx, cz = rng.uniform(-2, 2), rng.uniform(-3, 3)
        parts.append(box((1.2, 0.05, 0.8), (cx, 0.75, cz)))
        for sx in (-0.55, 0.55):
            for sz in (-0.35, 0.35):
                parts.append(box((0.05, 0.75, 0.05), (cx + sx, 0.375, cz + sz)))
    closed = list(parts)
    for _ in range(4):  # open-shell sofas (no bottom faces), like asset-store models
        s = box((1.8, 0.8, 0.9), (rng.uniform(-2, 2), 0.4, rng.uniform(-3, 3)), rng.uniform(0, np.pi))
        closed.append(s.copy())
        s.update_faces(s.face_normals[:, 1] > -0.5)
        s.remove_unreferenced_vertices()
        parts.append(s)
    for x, z in ((-1.0, 1.5), (1.5, -2.0)):
        c = trimesh.creation.cylinder(radius=0.2, height=2.0, sections=48)
        c.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
        c.apply_translation((x, 1.0, z))
        parts.append(c)
        closed.append(c)
    return parts, closed


def timed(fn, repeat: int = 1):
    """Best-of-``repeat`` wall and process-CPU seconds of ``fn()``, and its result."""
    best_wall, best_cpu = float("inf"), float("inf")
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best_wall, best_cpu = min(best_wall, time.perf_counter() - w0), min(best_cpu, time.process_time() - c0)
    return out, best_wall, best_cpu


def clip_like_joints(b: int, t: int = 196, j: int = 22, seed: int = 0) -> torch.Tensor:
    """``(b, t, j, 3)`` joints that move like people inside the room: a pelvis walking circles of
    0.5-1.5 m radius at 1.2 m/s (20 fps), the joints at fixed body offsets up to ~1.7 m high."""
    g = torch.Generator().manual_seed(seed)
    centre = torch.rand(b, 1, 2, generator=g) * torch.tensor([2.8, 4.8]) - torch.tensor([1.4, 2.4])
    radius = 0.5 + torch.rand(b, 1, 1, generator=g)
    phase = torch.rand(b, 1, generator=g) * 6.28 + torch.arange(t) * 1.2 / 20.0 / radius[..., 0]
    path = centre + radius * torch.stack([torch.sin(phase), torch.cos(phase)], dim=-1)  # (b, t, 2)
    offsets = torch.rand(j, 3, generator=g) * torch.tensor([0.6, 1.7, 0.3]) - torch.tensor([0.3, 0.0, 0.15])
    pelvis = torch.stack([path[..., 0], torch.zeros_like(path[..., 0]), path[..., 1]], dim=-1)
    return pelvis[:, :, None, :] + offsets


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--size", choices=["small", "full"], default="small")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = ap.parse_args()
    torch.manual_seed(0)
    rows: list[tuple[str, str, str]] = []

    parts, closed = trumans_size_room()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        grid, w, c = timed(lambda: voxelize(parts, layout=TRUMANS_LAYOUT))
    rows.append(("voxelize, TRUMANS room (300x100x400 @ 2 cm)", f"{w:.2f} s wall, {c:.2f} s CPU", f"{len(parts)} parts, {int(grid.occupancy.sum()):,} occupied"))
    sdf, w, c = timed(lambda: SDFGrid.from_occupancy(grid))
    rows.append(("SDFGrid.from_occupancy (scipy EDT x2)", f"{w:.2f} s wall, {c:.2f} s CPU", "12.0 M samples"))

    b = 64 if args.size == "full" else 16
    lo, hi = torch.tensor([-2.9, 0.0, -3.9]), torch.tensor([2.9, 2.0, 3.9])
    joint_sets = {
        "clip-like": clip_like_joints(b),
        "uniform random": torch.rand(b, 196, 22, 3, generator=torch.Generator().manual_seed(1)) * (hi - lo) + lo,
    }
    cpu_rate = None
    for name, joints in joint_sets.items():
        n = joints[..., 0].numel()
        sdf.query(joints)  # warm-up (builds the cached volume)
        _, w, c = timed(lambda: sdf.query(joints), repeat=5)
        cpu_rate = cpu_rate or n / w
        rows.append((f"SDFGrid.query CPU, {name} joints {tuple(joints.shape[:3])}", f"{n / w / 1e6:.2f} M points/s wall", f"{w * 1e3:.1f} ms wall, {c * 1e3:.1f} ms CPU per call = {n / c / 1e6:.1f} M points per CPU-second (goal >= 10 M/s)"))

    if args.device.startswith("cuda") and torch.cuda.is_available():
        sdf_gpu, jg = sdf.to(args.device), joint_sets["clip-like"].to(args.device)
        sdf_gpu.query(jg)
        torch.cuda.synchronize()

        def gpu_call():
            out = sdf_gpu.query(jg)
            torch.cuda.synchronize()
            return out

        _, w, _ = timed(gpu_call, repeat=20)
        rows.append((f"SDFGrid.query {torch.cuda.get_device_name()}", f"{jg[..., 0].numel() / w / 1e6:.0f} M points/s", f"{w * 1e3:.2f} ms per call"))

    union = trimesh.boolean.union(closed, engine="manifold")  # exact solid, sofas closed
    sub = joint_sets["clip-like"].reshape(-1, 3)[:: 37][: 2000 if args.size == "full" else 500].numpy().astype(np.float64)
    exact, w, _ = timed(lambda: -trimesh.proximity.signed_distance(union, sub))
    tm_rate = len(sub) / w
    ours = sdf.query(torch.from_numpy(sub)).numpy()
    far = (np.abs(exact) > 0.04) & (sub[:, 1] > 0.04)
    rows.append(("trimesh signed_distance (exact, union mesh), same points", f"{tm_rate / 1e3:.2f} k points/s wall", f"{len(sub)} points, extrapolated per point"))
    rows.append(("speed-up SDFGrid.query (clip-like) / trimesh", f"{cpu_rate / tm_rate:,.0f}x", "goal >= 100x"))
    rows.append(("|SDFGrid - exact| on those points, > 2 voxels from surface and floor", f"max {np.abs(ours - exact)[far].max() * 100:.2f} cm", f"mean {np.abs(ours - exact)[far].mean() * 100:.2f} cm, sign agreement {np.mean(np.sign(ours) == np.sign(exact)) * 100:.1f}%"))

    clips = 64 if args.size == "full" else 16
    origins, headings = torch.rand(clips, 2) * 2 - 1, torch.rand(clips) * 2 * np.pi
    local_grid(sdf, origins[:1], headings[:1])
    _, w, _ = timed(lambda: local_grid(sdf, origins, headings), repeat=3)
    rows.append((f"local_grid 24^3, batch of {clips} clips", f"{clips / w:,.0f} clips/s wall", f"{w * 1e3:.1f} ms per batch"))

    load = os.getloadavg()[0]
    print(f"\n### bench_scene ({args.size}, torch {torch.__version__}, {torch.get_num_threads()} CPU threads, load average {load:.1f} on {os.cpu_count()} cores)\n")
    print("| measurement | result | notes |\n|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
