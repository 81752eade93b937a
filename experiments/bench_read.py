"""Read throughput of the real-data readers and of the dataset folder.

    python experiments/bench_read.py [--files 200] [--out experiments/results/bench_read.json]

Writes, in a temporary folder, files shaped like the real datasets — HumanML3D layout
(``new_joints/*.npy`` [150, 22, 3] at 20 fps + 3 caption lines), AMASS-style ``.npz``
([600, 52, 3] at 120 fps: SMPL-H joints) and BVH (a LAFAN1-like 22-joint rig, 600 frames at
120 fps, rotations in ZYX order) — then times each reader's ``read_item`` over all files (the
files are in the page cache: this measures parsing, FK, resampling and validation, not the
disk), the lenient build into a dataset folder (``hvla data build``'s work: reading, feature
statistics, writing), and random access on the resulting folder.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import tempfile
import time

import numpy as np

from data_pipelines.dataset import MotionDataset, read_items_lenient, write_dataset
from data_pipelines.sources import get_source

# A LAFAN1-like rig: (name, parent, offset in cm, y up).
RIG = [
    ("Hips", None, (0, 95, 0)),
    ("LeftUpLeg", "Hips", (9, -5, 0)),
    ("LeftLeg", "LeftUpLeg", (0, -42, 0)),
    ("LeftFoot", "LeftLeg", (0, -42, 0)),
    ("LeftToe", "LeftFoot", (0, -6, 12)),
    ("RightUpLeg", "Hips", (-9, -5, 0)),
    ("RightLeg", "RightUpLeg", (0, -42, 0)),
    ("RightFoot", "RightLeg", (0, -42, 0)),
    ("RightToe", "RightFoot", (0, -6, 12)),
    ("Spine", "Hips", (0, 10, 0)),
    ("Spine1", "Spine", (0, 12, 0)),
    ("Spine2", "Spine1", (0, 12, 0)),
    ("Neck", "Spine2", (0, 14, 0)),
    ("Head", "Neck", (0, 10, 0)),
    ("LeftShoulder", "Spine2", (4, 10, 0)),
    ("LeftArm", "LeftShoulder", (14, 0, 0)),
    ("LeftForeArm", "LeftArm", (28, 0, 0)),
    ("LeftHand", "LeftForeArm", (25, 0, 0)),
    ("RightShoulder", "Spine2", (-4, 10, 0)),
    ("RightArm", "RightShoulder", (-14, 0, 0)),
    ("RightForeArm", "RightArm", (-28, 0, 0)),
    ("RightHand", "RightForeArm", (-25, 0, 0)),
]


def smooth_noise(rng, shape, scale):
    """Random motion that is smooth in time (cumulative noise, detrended)."""
    x = np.cumsum(rng.normal(size=shape), axis=0)
    x -= np.linspace(0, 1, shape[0])[(slice(None),) + (None,) * (len(shape) - 1)] * x[-1]
    return scale * x / (np.abs(x).max() + 1e-9)


def write_bvh(path, rng, frames=600, frame_time=1 / 120):
    children: dict = {}
    for name, parent, off in RIG:
        children.setdefault(parent, []).append((name, off))
    lines = ["HIERARCHY"]

    def emit(name, off, depth):
        ind = "  " * depth
        lines.append(f"{ind}{'ROOT' if depth == 0 else 'JOINT'} {name}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}  OFFSET {off[0]} {off[1]} {off[2]}")
        ch = "Zrotation Yrotation Xrotation"
        if depth == 0:
            lines.append(f"{ind}  CHANNELS 6 Xposition Yposition Zposition {ch}")
        else:
            lines.append(f"{ind}  CHANNELS 3 {ch}")
        kids = children.get(name, [])
        for child, coff in kids:
            emit(child, coff, depth + 1)
        if not kids:
            lines.extend([f"{ind}  End Site", f"{ind}  {{", f"{ind}    OFFSET 0 5 0", f"{ind}  }}"])
        lines.append(f"{ind}}}")

    emit(RIG[0][0], RIG[0][2], 0)
    root_pos = np.array([0.0, 95.0, 0.0]) + smooth_noise(rng, (frames, 3), 50.0) * [1, 0.05, 1]
    rot = smooth_noise(rng, (frames, len(RIG), 3), 30.0)
    motion = np.concatenate([root_pos, rot.reshape(frames, -1)], axis=1)
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {frame_time:.8f}"]
    lines += [" ".join(f"{v:.5f}" for v in row) for row in motion]
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def smpl_like(rng, frames, joints):
    """[frames, joints, 3] around a standing body (values only need to be valid motion)."""
    base = rng.normal(size=(joints, 3)) * 0.2 + np.array([0.0, 0.0, 1.0])
    return (base[None] + smooth_noise(rng, (frames, joints, 3), 0.3)).astype(np.float32)


def write_files(root: str, n: int, rng) -> dict[str, str]:
    hml = os.path.join(root, "humanml3d")
    os.makedirs(os.path.join(hml, "new_joints"))
    os.makedirs(os.path.join(hml, "texts"))
    amass = os.path.join(root, "amass")
    os.makedirs(amass)
    bvh = os.path.join(root, "bvh")
    os.makedirs(bvh)
    for i in range(n):
        j = smpl_like(rng, 150, 22)[..., [0, 2, 1]] * [1, 1, -1]  # y up, as HumanML3D
        np.save(os.path.join(hml, "new_joints", f"{i:06d}.npy"), j.astype(np.float32))
        with open(os.path.join(hml, "texts", f"{i:06d}.txt"), "w") as f:
            for k in range(3):
                f.write(f"a person walks forward and waves {k}#a/DET person/NOUN#0.0#0.0\n")
        np.savez(
            os.path.join(amass, f"{i:06d}.npz"),
            joints=smpl_like(rng, 600, 52),
            mocap_framerate=np.float64(120.0),
        )
        write_bvh(os.path.join(bvh, f"{i:06d}.bvh"), rng)
    return {"humanml3d": hml, "amass": amass, "bvh": bvh}


def time_reads(source: str, root: str) -> dict[str, float]:
    src = get_source(source)
    items = src.list_items(root)
    for item in items[:2]:  # warm the imports and the page cache
        src.read_item(item, root=root)
    t0 = time.perf_counter()
    clips = [c for item in items for c in src.read_item(item, root=root)]
    seconds = time.perf_counter() - t0
    frames = sum(c.num_frames for c in clips)
    return {
        "files": len(items),
        "clips": len(clips),
        "frames_out": frames,
        "seconds": seconds,
        "files_per_s": len(items) / seconds,
        "frames_out_per_s": frames / seconds,
    }


def time_build(source: str, root: str, out: str) -> dict[str, float]:
    src = get_source(source)
    items = src.list_items(root)
    t0 = time.perf_counter()
    bad: list = []
    clips = read_items_lenient(
        items, lambda p: src.read_item(p, root=root), progress=False, bad=bad
    )
    info = write_dataset(clips, out, source=source, fps=20.0, progress=False)
    seconds = time.perf_counter() - t0
    return {
        "clips": info["num_clips"],
        "seconds": seconds,
        "clips_per_s": info["num_clips"] / seconds,
    }


def time_dataset(path: str, rng) -> dict[str, float]:
    ds = MotionDataset(path)
    order = rng.permutation(len(ds))
    t0 = time.perf_counter()
    frames = sum(ds[int(i)].num_frames for i in order)
    seconds = time.perf_counter() - t0
    return {"clips": len(ds), "seconds": seconds, "clips_per_s": len(ds) / seconds,
            "frames_per_s": frames / seconds}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", type=int, default=200, help="files per format")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="experiments/results/bench_read.json")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    results: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        roots = write_files(tmp, args.files, rng)
        for source, root in roots.items():
            results[source] = time_reads(source, root)
            results[source]["build"] = time_build(source, root, os.path.join(tmp, f"ds_{source}"))
        results["dataset_random_access"] = time_dataset(os.path.join(tmp, "ds_amass"), rng)
    print(f"{'source':<12}{'files':>7}{'clips':>7}{'s':>8}{'files/s':>10}{'frames/s':>12}"
          f"{'build clips/s':>15}")  # fmt: skip
    for source in roots:
        r = results[source]
        print(f"{source:<12}{r['files']:>7}{r['clips']:>7}{r['seconds']:>8.2f}"
              f"{r['files_per_s']:>10.0f}{r['frames_out_per_s']:>12.0f}"
              f"{r['build']['clips_per_s']:>15.0f}")  # fmt: skip
    d = results["dataset_random_access"]
    print(f"dataset folder random access: {d['clips_per_s']:.0f} clips/s, "
          f"{d['frames_per_s']:.0f} frames/s")  # fmt: skip
    results["meta"] = {
        "date": datetime.date.today().isoformat(),
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "processor": platform.processor(),
        "files_per_format": args.files,
    }
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(results, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
