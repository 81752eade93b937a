"""Rendering throughput of the vision scenes' head camera (``hvla_jax.vision.scenes.Renderer``).

    MUJOCO_GL=egl python experiments/bench_render.py [--size 96] [--num 500] \
        [--out experiments/results/bench_render_cpu.json]

Samples ``--num`` scenes (all eight tasks in turn), then times, per image size: building the
renderer (compiling the scene model and opening the OpenGL context), ``render(scene)`` over all
scenes after a warm-up (images/s), and a whole dataset item — scene, instruction, scripted motion,
success test and image (items/s in one process). Prints a markdown table and writes JSON.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from data_pipelines.vision_data import make_item  # noqa: E402
from hvla_jax.vision import scenes, tasks  # noqa: E402

WARMUP = 10


def _gl_renderer(renderer: scenes.Renderer) -> str:
    """The OpenGL implementation behind the renderer's context (e.g. llvmpipe: software)."""
    try:
        from OpenGL import GL

        renderer._renderer._gl_context.make_current()
        return GL.glGetString(GL.GL_RENDERER).decode()
    except Exception as e:  # informational only
        return f"unknown ({type(e).__name__})"


def bench(size: int, num: int) -> dict:
    sc = [scenes.sample_scene(tasks.TASKS[i % len(tasks.TASKS)], i // len(tasks.TASKS))
          for i in range(num)]  # fmt: skip
    t0 = time.perf_counter()
    renderer = scenes.Renderer(size, size)
    build_s = time.perf_counter() - t0
    gl = _gl_renderer(renderer)
    for s in sc[:WARMUP]:
        renderer.render(s)
    t0 = time.perf_counter()
    for s in sc:
        renderer.render(s)
    render_s = time.perf_counter() - t0
    items = max(num // 4, 1)
    t0 = time.perf_counter()
    for i in range(items):
        item = make_item(tasks.TASKS[i % len(tasks.TASKS)], i // len(tasks.TASKS))
        renderer.render(item["scene"])
    item_s = time.perf_counter() - t0
    renderer.close()
    return {
        "size": size,
        "images": num,
        "build_s": round(build_s, 3),
        "render_s": round(render_s, 3),
        "images_per_s": round(num / render_s, 1),
        "ms_per_image": round(1000 * render_s / num, 2),
        "items": items,
        "items_per_s": round(items / item_s, 1),
        "gl_renderer": gl,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, nargs="+", default=[96], help="image H = W (pixels)")
    parser.add_argument("--num", type=int, default=500, help="images to render per size")
    parser.add_argument("--out", default="experiments/results/bench_render_cpu.json")
    args = parser.parse_args()
    if args.num < 1 or min(args.size) < 8:
        parser.error("--num must be >= 1 and --size >= 8")
    rows = [bench(s, args.num) for s in args.size]
    print("| size | images | build (s) | images/s | ms/image | items/s (scene+motion+image) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(
            f"| {r['size']}x{r['size']} | {r['images']} | {r['build_s']:.2f} | "
            f"{r['images_per_s']:.1f} | {r['ms_per_image']:.2f} | {r['items_per_s']:.1f} |"
        )
    print(f"MUJOCO_GL={os.environ.get('MUJOCO_GL')}, OpenGL: {rows[0]['gl_renderer']}")
    results = {
        "benchmark": "vision_render",
        "results": rows,
        "mujoco_gl": os.environ.get("MUJOCO_GL"),
        "camera": {"fovy_deg": scenes.CAMERA_FOVY_DEG, "pitch_deg": scenes.CAMERA_PITCH_DEG},
        "shadows": False,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "processor": platform.processor(),
        "python": platform.python_version(),
    }
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(results, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
