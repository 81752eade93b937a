"""How fast the host packs the language model's training batches, by worker count.

    python experiments/bench_lm_packing.py [--tokens data/tokens10k]
        [--config experiments/lm_gpu_medium.py] [--workers 0,1,2] [--batches 200]
        [--out experiments/results/bench_lm_packing.json]

Builds the training run's stage-2 batches (``hvla_jax.lm.runner.training_batches``, as
``hvla lm train`` does: the config's batch size, context, mixture, crops and packing) and times ``--batches`` of them through
``data_pipelines.windows.prefetch`` after ``--warmup`` untimed ones (which also start the worker
processes), for each worker count (0: the one background thread). Compare the ms a batch with
the device's step (``experiments/bench_lm.py``): when packing is slower, training waits for it
(``train/input_wait`` in the training log).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import time


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--tokens", default="data/tokens10k", help="an `hvla lm data` folder")
    p.add_argument("--config", default="experiments/lm_gpu_medium.py")
    p.add_argument("--workers", default="0,1,2", help="comma list of worker counts")
    p.add_argument("--batches", type=int, default=200)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--out", default="experiments/results/bench_lm_packing.json")
    args = p.parse_args()
    if args.batches < 1 or args.warmup < 0:
        p.error(f"--batches {args.batches} / --warmup {args.warmup}: expected >= 1 / >= 0")
    try:
        workers = [int(x) for x in args.workers.split(",")]
    except ValueError:
        p.error(f"--workers {args.workers!r}: expected a comma list of counts, e.g. 0,1,2")

    from data_pipelines.instructions import TokenDataset
    from data_pipelines.windows import prefetch
    from hvla_jax import config as cfg_lib
    from hvla_jax.lm import runner

    if not os.path.isfile(os.path.join(args.tokens, "info.json")):
        raise SystemExit(
            f"--tokens {args.tokens}: no info.json (expected an `hvla lm data` folder)"
        )
    t = cfg_lib.load_config_file(args.config).lm_train
    data = TokenDataset(args.tokens)
    vocab = runner._vocab(data.text, data)
    # the training run's own batches (stage 2's: the steps after stage 1's)
    make = runner.training_batches(t, data, args.tokens, vocab, data.text)
    first = t.low_quality_steps
    rows = []
    for w in workers:
        it = prefetch(make, range(first, first + args.warmup + args.batches), workers=w)
        for _ in range(args.warmup):
            next(it)
        t0 = time.perf_counter()
        for _ in range(args.batches):
            next(it)
        dt = time.perf_counter() - t0
        it.close()
        rows.append({"workers": w, "batches_per_s": args.batches / dt,
                     "ms_per_batch": dt / args.batches * 1e3})  # fmt: skip
    print(f"\n{platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"{t.batch_size} x {t.seq_len} batches of {args.tokens}")  # fmt: skip
    print(f"{'workers':>7} {'batches/s':>10} {'ms a batch':>11}")
    for r in rows:
        print(f"{r['workers']:>7} {r['batches_per_s']:>10.1f} {r['ms_per_batch']:>11.1f}")
    out = {
        "date": datetime.date.today().isoformat(),
        "cpu_count": os.cpu_count(),
        "config": args.config,
        "tokens": args.tokens,
        "batch_size": t.batch_size,
        "seq_len": t.seq_len,
        "batches": args.batches,
        "warmup": args.warmup,
        "rows": rows,
    }
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
