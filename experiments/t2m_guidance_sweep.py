"""Caption guidance against fidelity: tier-D FID / Diversity / R-precision / MM-Dist of each
model at several classifier-free guidance weights (``hvla eval t2m --guidance``), one table,
JSON and plot.

    python experiments/t2m_guidance_sweep.py --evaluator runs/evaluator_cpu --data data/synth10k \
        --model shipped=hvla_jax/assets/models/lm:hvla_jax/assets/models/tokenizer \
        --model blank10=runs/lm_cfg_ft:hvla_jax/assets/models/tokenizer \
        --weights 1 1.5 2 3 4 6 --limit 128 --max-frames 88 --repeats 3 \
        --out experiments/results/t2m_cpu_guidance

Each weight is a separate ``run_tables`` call (the weight is a compile-time constant of the
decoding program); the held-out clips, captions and seeds are the same for every cell, so the
w = 1 row reproduces ``hvla eval t2m`` without guidance.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys

import jax


def main(argv: list[str] | None = None) -> int:
    from hvla_jax.eval import t2m_tables
    from hvla_jax.eval.evaluator_runner import load_evaluator
    from hvla_jax.eval_commands import load_held_out, load_models

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--evaluator", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", action="append", required=True, metavar="NAME=LM_DIR:TOKENIZER_DIR")
    ap.add_argument("--weights", type=float, nargs="+", default=[1.0, 1.5, 2.0, 3.0, 4.0])
    ap.add_argument("--split", default="test")
    ap.add_argument("--split-key", default="split_random")
    ap.add_argument("--limit", type=int, default=128)
    ap.add_argument("--max-frames", type=int, default=88)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--temperature", type=float, default=1.0)
    ap.add_argument("--guidance-steps", type=int, default=0,
                    help="guide only the first N token steps of each motion (0 = all)")  # fmt: skip
    ap.add_argument(
        "--mm-captions",
        type=int,
        default=0,
        help="MultiModality over this many captions a repeat (0 = off, as before)",
    )
    ap.add_argument("--mm-generations", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    bad = [w for w in args.weights if w < 0]
    if bad:
        ap.error(f"--weights: {bad}: guidance weights are at least 0 (1 = off)")
    if args.guidance_steps < 0:
        ap.error(f"--guidance-steps {args.guidance_steps}: expected >= 0 (0 = every step)")

    evaluator = load_evaluator(args.evaluator)
    held, idx = load_held_out(args)
    models = load_models(args.model)
    os.makedirs(args.out, exist_ok=True)
    rows, real = [], None
    for w in args.weights:
        res = t2m_tables.run_tables(
            models, evaluator, held, tiers=("D",), repeats=args.repeats, batch=args.batch,
            temperature=args.temperature, guidance=w, guidance_steps=args.guidance_steps,
            mm_captions=args.mm_captions, mm_generations=args.mm_generations,
            progress=lambda m, w=w: print(f"w={w}: {m}"),
        )  # fmt: skip
        real = res.pop("real")
        reconstructed = res.pop("reconstructed", {})
        for name, tiers in res.items():
            rows.append({"model": name, "guidance": w, **tiers["D"]})
        with open(os.path.join(args.out, "guidance.json"), "w") as f:  # after every weight
            json.dump(_payload(args, idx, real, rows, reconstructed), f, indent=2)
    md = _markdown(real, rows, {n: r["D"] for n, r in reconstructed.items()})
    with open(os.path.join(args.out, "guidance.md"), "w") as f:
        f.write(md)
    print(md)
    _plot(rows, real, os.path.join(args.out, "guidance.png"))
    print(f"wrote {args.out}/guidance.md, guidance.json and guidance.png")
    return 0


def _payload(args, idx, real, rows, reconstructed) -> dict:
    dev = jax.devices()[0]
    return {
        "meta": {"date": datetime.date.today().isoformat(), "device": f"{dev.platform}: {dev.device_kind}",
                 "data": args.data, "split": args.split, "clips": len(idx), "repeats": args.repeats,
                 "evaluator": args.evaluator, "models": args.model, "temperature": args.temperature,
                 "guidance_steps": args.guidance_steps},
        "real": real["D"] if "D" in real else real,
        "reconstructed": {n: r["D"] for n, r in reconstructed.items()},
        "rows": rows,
    }  # fmt: skip


def _cell(est) -> str:
    return f"{est['mean']:.3f} ± {est['ci95']:.3f}"


def _markdown(real, rows, reconstructed=None) -> str:
    keys = ("fid", "diversity", "r_precision_top1", "r_precision_top3", "mm_dist")
    head = (
        "| model | guidance w | FID ↓ | Diversity → | R-precision top-1 ↑ | top-3 ↑ | MM-Dist ↓ |"
    )
    lines = [head, "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    r = real["D"] if "D" in real else real
    lines.append("| real | | " + " | ".join(_cell(r[k]) for k in keys) + " |")
    for name, rr in (reconstructed or {}).items():
        lines.append(f"| real, {name}'s tokenizer round trip | | "
                     + " | ".join(_cell(rr[k]) for k in keys) + " |")  # fmt: skip
    models = list(dict.fromkeys(r["model"] for r in rows))
    for row in sorted(rows, key=lambda r: (models.index(r["model"]), r["guidance"])):
        lines.append(f"| {row['model']} | {row['guidance']:g} | "
                     + " | ".join(_cell(row[k]) for k in keys) + " |")  # fmt: skip
    return "\n".join(lines) + "\n"


def _plot(rows, real, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for name in dict.fromkeys(r["model"] for r in rows):
        mine = sorted((r for r in rows if r["model"] == name), key=lambda r: r["guidance"])
        w = [r["guidance"] for r in mine]
        for a, key, label in (
            (ax[0], "r_precision_top3", "R-precision top-3"),
            (ax[1], "fid", "FID"),
        ):
            a.errorbar(w, [r[key]["mean"] for r in mine], yerr=[r[key]["ci95"] for r in mine],
                       marker="o", capsize=3, label=name)  # fmt: skip
            a.set_xlabel("caption guidance weight w")
            a.set_ylabel(label)
    r = real["D"] if "D" in real else real
    ax[0].axhline(r["r_precision_top3"]["mean"], color="k", ls="--", label="real motion")
    ax[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
