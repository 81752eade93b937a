"""What caption guidance costs in decoding: batched motion generation without guidance, guided
throughout, and guided on the first token steps only (the twins dropped after them).

    python experiments/bench_guidance.py --lm hvla_jax/assets/models/lm --batch 64 --steps 22

``hvla_jax.lm.generation.generate_answers`` on ``--batch`` caption prompts, each answer fixed
at ``--steps`` token steps (22 = the 88 frames of the text-to-motion tables). Guidance doubles
the rows (each prompt has a twin without its caption); with ``guidance_steps`` N the twins are
dropped after the first N steps, so the rest costs what unguided decoding does. Predicted
cost relative to unguided decoding: 2 when guided throughout; (2 N + (steps - N)) / steps
after N guided steps, prefill aside. Median wall time of ``--repeats`` runs after one
warm-up run (compilation) per setting; JSON beside the printed table.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import time

import jax
import numpy as np

from hvla_jax.lm.generation import caption_prompt, generate_answers
from hvla_jax.lm.runner import load_lm

CAPTIONS = ("a person walks forward", "a person jumps in place", "someone waves with the right "
            "hand", "a person kicks with the left leg", "a person turns around and sits down",
            "a person runs in a circle", "someone punches forward twice", "a person dances")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lm", default="hvla_jax/assets/models/lm")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=22, help="token steps per answer")
    ap.add_argument("--guidance", type=float, default=3.0)
    ap.add_argument("--guided-steps", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="experiments/results/bench_guidance_cpu.json")
    args = ap.parse_args(argv)
    if args.batch < 1 or args.steps < 1 or args.repeats < 1:
        ap.error("--batch, --steps and --repeats: expected at least 1")
    bad = [n for n in args.guided_steps if not 0 < n < args.steps]
    if bad:
        ap.error(f"--guided-steps {bad}: expected 0 < N < --steps {args.steps}")

    lm = load_lm(args.lm)
    prompts = [caption_prompt(CAPTIONS[i % len(CAPTIONS)]) for i in range(args.batch)]
    settings = [("unguided", 1.0, 0), (f"w = {args.guidance:g}, every step", args.guidance, 0)]
    settings += [(f"w = {args.guidance:g}, first {n} steps", args.guidance, n)
                 for n in args.guided_steps]  # fmt: skip
    rows = []
    for name, w, n in settings:

        def run(seed, w=w, n=n):
            t0 = time.perf_counter()
            out = generate_answers(lm, prompts, jax.random.PRNGKey(seed), kind="motion",
                                   min_steps=args.steps, max_steps=args.steps, guidance=w,
                                   guidance_steps=n)  # fmt: skip
            assert all(len(a) == args.steps * lm.vocab.num_parts + 2 for a in out)
            return time.perf_counter() - t0

        cold = run(0)
        times = [run(1 + r) for r in range(args.repeats)]
        predicted = 1.0 if w == 1.0 else (2.0 if n == 0 else (2 * n + args.steps - n) / args.steps)
        rows.append({"setting": name, "guidance": w, "guidance_steps": n,
                     "seconds": float(np.median(times)), "cold_seconds": cold,
                     "predicted_vs_unguided": predicted})  # fmt: skip
        print(f"{name}: {rows[-1]['seconds']:.2f} s (first run {cold:.1f} s)", flush=True)
    base = rows[0]["seconds"]
    tokens = args.batch * (args.steps * lm.vocab.num_parts + 3)
    dev = jax.devices()[0]
    print(f"\n{dev.device_kind}: {args.batch} answers of {args.steps} token steps, {args.lm}\n")
    print("| decoding | wall time | answer tokens/s | vs unguided | predicted |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for r in rows:
        r["vs_unguided"] = r["seconds"] / base
        r["tokens_per_s"] = tokens / r["seconds"]
        print(f"| {r['setting']} | {r['seconds']:.2f} s | {r['tokens_per_s']:.0f} | "
              f"{r['vs_unguided']:.2f} | {r['predicted_vs_unguided']:.2f} |")  # fmt: skip
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"meta": {"date": datetime.date.today().isoformat(),
                            "device": f"{dev.platform}: {dev.device_kind}", "lm": args.lm,
                            "batch": args.batch, "steps": args.steps, "repeats": args.repeats},
                   "rows": rows}, f, indent=2)  # fmt: skip
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
