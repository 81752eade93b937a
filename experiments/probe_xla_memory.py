"""What XLA allocates for the tokenizer's compiled programs, and which buffers are the big ones.

    python experiments/probe_xla_memory.py --config experiments/tokenizer_default.py \
        [--set tokenizer_train.batch_size=256] [--programs train,eval] \
        [--eval-frames 200] [--eval-clips 500] [--eval-chunk 64] [--eval-bucket 32] \
        [--dump /tmp/xla_dump] [--out experiments/results/probe_xla_memory.json]

No dataset: every program is lowered on abstract inputs of the shapes the CLI gives it
(features are ``F.FEATURE_DIM`` wide; the feature statistics are zeros and ones) and compiled
with ``jax.jit(...).lower(...).compile()``, one program at a time. The programs are the very
ones the CLI builds:

* ``train``: :func:`~hvla_jax.tokenizer.training.make_train_step` (``hvla tokenizer train``),
  on a batch ``[batch_size, window, 93]`` and the state :func:`init_state` makes;
* ``encode`` / ``decode``: :func:`api.encode_features` / :func:`api.decode_tokens`, which
  :func:`evaluate.reconstruct_batch` compiles once per length bucket; probed at the largest
  bucket (``--eval-frames`` rounded up to ``--eval-bucket``) holding ``--eval-clips`` clips;
* ``metrics``: :func:`evaluate._metrics`, the chunked, padded clip-metrics program of
  ``hvla tokenizer eval`` (``[--eval-chunk, --eval-frames, 15, 3]``, padded to the longest
  clip, which for the synthetic data is ``max_clip_frames`` = 200 frames at 20 fps).

``eval`` stands for encode, decode and metrics. The eager, op-by-op parts of the eval
(``F.recover_joints`` after decoding, the perplexity) compile one small program per primitive
and are not probed.

Per program: compile seconds, ``memory_analysis()`` (argument, output, temp, alias and code
sizes) and ``cost_analysis()`` (flops, bytes accessed). With ``--dump DIR`` XLA writes its
optimised HLO and buffer assignment to DIR (``XLA_FLAGS=--xla_dump_to=DIR
--xla_dump_hlo_as_text``, set before JAX is imported, and the same as per-compile options,
so that it also works where JAX is already running); the ``*buffer-assignment.txt`` file of
each probed module is parsed and its largest allocations and logical buffers are printed with
the HLO instruction that defines each (opcode, JAX op name, source line).
"""

from __future__ import annotations

import argparse
import datetime
import glob
import json
import os
import platform
import re
import sys
import time

GIB = 2.0**30
EVAL_PROGRAMS = ("encode", "decode", "metrics")
ALL_PROGRAMS = ("train", *EVAL_PROGRAMS)


# --------------------------------------------------------------------------------------------
# XLA's dump files (plain text; nothing here imports JAX)

# "allocation 3: size 1024, parameter 0, shape |f32[256]| at ShapeIndex {}:"
_ALLOCATION = re.compile(r"^\s*allocation\s+(\d+):\s*size\s+(\d+)\s*,?\s*(.*?):?\s*$")
# " value: <78 compare_convert_fusion{1} @0> (size=524288,offset=0): f32[256,512]{1,0}"
_VALUE = re.compile(
    r"^\s*value:\s*<\s*(\d+)\s+(\S+?)\s*(?:@(\d+))?\s*>\s*"
    r"(?:\(\s*size\s*=\s*(\d+)\s*,\s*offset\s*=\s*(\d+)\s*\))?\s*:?\s*(.*)$"
)
_TOTAL = re.compile(r"^\s*Total bytes used:\s*(\d+)")
# "  ROOT %name = f32[2,3]{1,0} opcode(%a, %b), attr=..., metadata={...}"
_INSTRUCTION = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*)$")
_OPCODE = re.compile(r"^(?:\([^=]*?\)|[\w\[\],{}:#*]+(?:\{[^}]*\})?)\s+([\w\-]+)\(")
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_SOURCE = re.compile(r'source_file="([^"]*)"\s+source_line=(\d+)')
_STACK_FRAME = re.compile(r"stack_frame_id=(\d+)")
_ATTRS = re.compile(
    r"\b(custom_call_target=\"[^\"]*\"|batch_group_count=\d+|feature_group_count=\d+"
    r"|dim_labels=\S+?(?=,|$)|window=\{[^}]*\}|kind=k\w+|calls=%[\w.\-]+)"
)


def parse_buffer_assignment(text: str) -> dict:
    """XLA's ``*buffer-assignment.txt`` -> {"allocations": [...], "values": [...], "total_bytes"}.

    allocations: {"index", "size", "kind" (the text after the size: parameter, constant,
    preallocated-temp, maybe-live-out, ...), "values" (how many logical buffers it holds)};
    values: {"id", "name" (the HLO instruction, with its tuple index), "instruction" (without
    it), "size", "offset", "shape", "allocation"}; total_bytes: XLA's "Total bytes used", else
    the allocations' sizes summed. Lines it does not recognise are skipped.
    """
    allocations: list[dict] = []
    values: list[dict] = []
    total = None
    current = None
    for line in text.splitlines():
        m = _ALLOCATION.match(line)
        if m:
            current = {"index": int(m[1]), "size": int(m[2]), "kind": m[3].strip(), "values": 0}
            allocations.append(current)
            continue
        m = _VALUE.match(line)
        if m:
            name = m[2]
            size = int(m[4]) if m[4] is not None else None
            values.append({
                "id": int(m[1]), "name": name, "instruction": name.split("{", 1)[0],
                "size": size if size is not None else (current or {}).get("size", 0),
                "offset": int(m[5]) if m[5] is not None else None, "shape": m[6].strip(),
                "allocation": current["index"] if current else None,
            })  # fmt: skip
            if current is not None:
                current["values"] += 1
            continue
        m = _TOTAL.match(line)
        if m:
            total = int(m[1])
            current = None  # the lists after it ("Used values:") name values, not holdings
    if total is None and allocations:  # not every XLA writes the total
        total = sum(a["size"] for a in allocations)
    return {"allocations": allocations, "values": values, "total_bytes": total}


def parse_hlo_locations(text: str) -> dict[int, str]:
    """The ``StackFrames`` table of an HLO text dump -> {stack_frame_id: "file:line < caller
    file:line"}: the frame's own location, then (where that is in a library) the innermost
    caller in this repository. Empty when the dump has no such table."""
    files, locations, frames = {}, {}, {}
    section = None
    for line in text.splitlines():
        s = line.strip()
        if s in ("FileNames", "FunctionNames", "FileLocations", "StackFrames"):
            section = s
            continue
        m = re.match(r"^(\d+)\s+(.*)$", s)
        if not m:
            section = None  # a blank line or the HLO itself ends a table
            continue
        if section is None:
            continue
        key, rest = int(m[1]), m[2]
        if section == "FileNames":
            files[key] = rest.strip('"')
        elif section == "FileLocations":
            f = re.search(r"file_name_id=(\d+)", rest)
            ln = re.search(r"\bline=(\d+)", rest)
            if f and ln:
                locations[key] = (int(f[1]), int(ln[1]))
        elif section == "StackFrames":
            loc = re.search(r"file_location_id=(\d+)", rest)
            par = re.search(r"parent_frame_id=(\d+)", rest)
            if loc:
                frames[key] = (int(loc[1]), int(par[1]) if par else 0)
    # The XLA of jax 0.10 writes parent_frame_id one above the parent's id (the outermost
    # frame names itself); an XLA whose frames never name themselves is taken at its word.
    shift = 1 if any(k == p for k, (_, p) in frames.items()) else 0

    def where(frame):
        fid, line = locations.get(frames[frame][0], (None, None))
        return None if fid is None else (_short_path(files.get(fid, "?")), line)

    out = {}
    for frame in frames:
        own = where(frame)
        if own is None:
            continue
        text_ = f"{own[0]}:{own[1]}"
        if not _in_repo(own[0]):  # a library's line: name the repository's line that led there
            seen, cur = {frame}, frame
            while True:
                cur = frames[cur][1] - shift
                if cur not in frames or cur in seen:
                    break
                seen.add(cur)
                w = where(cur)
                if w and _in_repo(w[0]):
                    text_ += f" < {w[0]}:{w[1]}"
                    break
        out[frame] = text_
    return out


def _in_repo(path: str) -> bool:
    return path.startswith(("hvla_jax/", "data_pipelines/")) or (
        path.startswith("experiments/") and not path.endswith("probe_xla_memory.py")
    )


def _short_path(path: str) -> str:
    for root in ("hvla_jax/", "data_pipelines/", "experiments/", "site-packages/"):
        i = path.rfind(root)
        if i >= 0:
            return path[i:] if root != "site-packages/" else path[i + len(root) :]
    return path


def parse_hlo_instructions(text: str) -> dict[str, dict]:
    """Optimised HLO text -> {instruction name: {"opcode", "op_name", "source", "attrs",
    "calls", "hlo"}}; a fusion's op_name is its root's when its own line has none."""
    where = parse_hlo_locations(text)
    out: dict[str, dict] = {}
    roots: dict[str, str] = {}  # computation -> its ROOT instruction
    computation = None
    for line in text.splitlines():
        head = re.match(r"^\s*(?:ENTRY\s+)?%?([\w.\-]+)\s*(?:\(.*\))?\s*->.*\{\s*$", line)
        if head and "=" not in line.split("(")[0]:
            computation = head[1]
            continue
        m = _INSTRUCTION.match(line)
        if not m:
            continue
        name, rest = m[1], m[2]
        op = _OPCODE.match(rest)
        op_name = _OP_NAME.search(rest)
        src = _SOURCE.search(rest)
        frame = _STACK_FRAME.search(rest)
        source = f"{_short_path(src[1])}:{src[2]}" if src else None
        if source is None and frame:
            source = where.get(int(frame[1]))
        attrs = _ATTRS.findall(rest)
        calls = next((a.split("%", 1)[1] for a in attrs if a.startswith("calls=")), None)
        out[name] = {
            "opcode": op[1] if op else None,
            "op_name": op_name[1] if op_name else None,
            "source": source,
            "attrs": [a for a in attrs if not a.startswith("calls=")],
            "calls": calls,
            "hlo": re.sub(r",?\s*metadata=\{[^}]*\}", "", line.strip())[:400],
        }
        if line.lstrip().startswith("ROOT") and computation:
            roots[computation] = name
    for info in out.values():  # fusions: the JAX op of what they compute
        root = roots.get(info["calls"]) if info["calls"] else None
        if root and root in out:
            r = out[root]
            info["fused_root"] = r["opcode"]
            info["op_name"] = info["op_name"] or r["op_name"]
            info["source"] = info["source"] or r["source"]
            info["attrs"] = info["attrs"] + [a for a in r["attrs"] if a not in info["attrs"]]
    return out


def top_buffers(assignment: dict, hlo: dict[str, dict] | None = None, k: int = 15) -> dict:
    """The k largest allocations and logical buffers, each value with its HLO instruction."""
    hlo = hlo or {}
    allocs = sorted(assignment["allocations"], key=lambda a: -a["size"])[:k]
    values = []
    for v in sorted(assignment["values"], key=lambda v: -(v["size"] or 0))[:k]:
        info = hlo.get(v["instruction"], {})
        values.append({**v, **{key: info.get(key) for key in
                               ("opcode", "fused_root", "op_name", "source", "attrs", "hlo")}})  # fmt: skip
    return {"allocations": allocs, "values": values}


def dump_files(
    dump_dir: str, since: float, module: str | None, run_started: float | None = None
) -> tuple[str | None, str | None, bool]:
    """(buffer assignment, optimised HLO, reused) of the module named ``module`` (None: any)
    that XLA wrote into dump_dir at or after ``since``, the newest if several. None found, the
    newest one of that name written since ``run_started``, with reused True: JAX compiled the
    same program earlier in this run (e.g. the metrics program of another config: it does not
    depend on the tokenizer) and handed back that executable without compiling, so without
    dumping, again."""

    def written(after):
        pattern = os.path.join(dump_dir, "**", "*buffer-assignment.txt")
        found = [p for p in glob.glob(pattern, recursive=True) if os.path.getmtime(p) >= after - 1]
        return [p for p in found if not module or f".{module}." in os.path.basename(p)]

    found, reused = written(since), False
    if not found and run_started is not None:
        found, reused = written(run_started), True
    if not found:
        return None, None, False
    ba = max(found, key=os.path.getmtime)
    hlo = ba[: -len("-buffer-assignment.txt")] + ".txt"
    return ba, (hlo if os.path.exists(hlo) else None), reused


# --------------------------------------------------------------------------------------------
# The programs


def _programs(names, cfg, args):
    """{name: (jitted function, args to lower with)}: the CLI's programs, abstract inputs."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from hvla_jax import features as F
    from hvla_jax import skeleton
    from hvla_jax.tokenizer import api, evaluate
    from hvla_jax.tokenizer.runner import to_tokenizer
    from hvla_jax.tokenizer.training import init_state, make_train_step

    tk, tcfg, fps = cfg.tokenizer, cfg.tokenizer_train, float(cfg.data.fps)
    stats = F.FeatureStats(
        np.zeros(F.FEATURE_DIM, np.float32), np.ones(F.FEATURE_DIM, np.float32), 1
    )
    x0 = jnp.zeros((tcfg.batch_size, tcfg.window, F.FEATURE_DIM), jnp.float32)
    state = jax.eval_shape(lambda: init_state(tk, tcfg, x0, jax.random.PRNGKey(tcfg.seed)))
    f32 = lambda *shape: jax.ShapeDtypeStruct(shape, jnp.float32)
    out, shapes = {}, {}
    frames = args.eval_frames
    bucket = evaluate._bucket(frames, evaluate._bucket(args.eval_bucket, tk.frames_per_token))
    for name in names:
        if name == "train":
            step = make_train_step(tk, tcfg, stats, fps)
            out[name] = (step, (state, f32(tcfg.batch_size, tcfg.window, F.FEATURE_DIM)))
            shapes[name] = {"batch": [tcfg.batch_size, tcfg.window, F.FEATURE_DIM]}
            continue
        tok = to_tokenizer(state, tk, stats, fps)
        if name == "encode":
            out[name] = (api.encode_features, (tok, f32(args.eval_clips, bucket, F.FEATURE_DIM)))
            shapes[name] = {"features": [args.eval_clips, bucket, F.FEATURE_DIM]}
        elif name == "decode":
            t = bucket // tk.frames_per_token
            idx = jax.ShapeDtypeStruct((args.eval_clips, t, tk.num_streams), jnp.int32)
            out[name] = (api.decode_tokens, (tok, idx))
            shapes[name] = {"tokens": [args.eval_clips, t, tk.num_streams]}
        elif name == "metrics":
            joints = f32(args.eval_chunk, frames, skeleton.NUM_JOINTS, 3)
            mask = jax.ShapeDtypeStruct((args.eval_chunk, frames), jnp.bool_)
            out[name] = (evaluate._metrics, (joints, joints, mask, fps))
            shapes[name] = {"joints": list(joints.shape), "mask": list(mask.shape)}
    return out, shapes


def _memory(compiled) -> dict:
    try:
        m = compiled.memory_analysis()
    except Exception as e:  # noqa: BLE001 - a backend without it
        return {"error": repr(e)}
    if m is None:
        return {}
    keys = ("argument", "output", "alias", "temp", "generated_code")
    out = {k: getattr(m, f"{k}_size_in_bytes", None) for k in keys}
    for k in keys:  # host-memory-space figures, where the backend has them
        v = getattr(m, f"host_{k}_size_in_bytes", None)
        if v:
            out[f"host_{k}"] = v
    if None not in (out["argument"], out["output"], out["temp"], out["alias"]):
        out["total"] = out["argument"] + out["output"] + out["temp"] - out["alias"]
    return out


def _cost(compiled) -> dict:
    try:
        c = compiled.cost_analysis()
    except Exception as e:  # noqa: BLE001
        return {"error": repr(e)}
    if isinstance(c, list | tuple):
        c = c[0] if c else {}
    c = c or {}
    return {k: float(c[k]) for k in ("flops", "bytes accessed", "transcendentals") if k in c}


def probe(name, fn, lower_args, args, cfg_name: str) -> dict:
    opts = {"xla_dump_to": args.dump, "xla_dump_hlo_as_text": True} if args.dump else None
    started = time.time()  # dump files written from now on are this program's
    t0 = time.perf_counter()
    lowered = fn.lower(*lower_args)
    t1 = time.perf_counter()
    compiled = lowered.compile(compiler_options=opts) if opts else lowered.compile()
    row = {"config": cfg_name, "program": name, "lower_s": t1 - t0,
           "compile_s": time.perf_counter() - t1, "memory": _memory(compiled),
           "cost": _cost(compiled)}  # fmt: skip
    try:
        module = compiled.as_text().split("\n", 1)[0].split()[1].rstrip(",")
    except Exception:  # noqa: BLE001
        module = None
    row["module"] = module
    if args.dump:
        ba, hlo_path, reused = dump_files(args.dump, started, module, args.run_started)
        row["buffer_assignment_file"] = ba
        row["dump_reused"] = reused
        if ba is None:
            row["top"] = None
            print(f"[probe] {name}: no *buffer-assignment.txt for {module} in {args.dump}",
                  file=sys.stderr)  # fmt: skip
        else:
            with open(ba) as f:
                assignment = parse_buffer_assignment(f.read())
            hlo = {}
            if hlo_path:
                with open(hlo_path) as f:
                    hlo = parse_hlo_instructions(f.read())
            row["hlo_file"] = hlo_path
            row["buffer_total_bytes"] = assignment["total_bytes"]
            row["num_allocations"] = len(assignment["allocations"])
            row["num_values"] = len(assignment["values"])
            row["top"] = top_buffers(assignment, hlo, args.top)
            if not assignment["values"]:
                print(f"[probe] {name}: parsed no logical buffers out of {ba}: its format is "
                      "not the one this parser knows", file=sys.stderr)  # fmt: skip
    return row


# --------------------------------------------------------------------------------------------
# Output


def _gib(v) -> str:
    return "-" if v is None else f"{v / GIB:.3f}"


def _size(v) -> str:
    if v is None:
        return "-"
    for unit, div in (("GiB", GIB), ("MiB", 2.0**20), ("KiB", 2.0**10)):
        if v >= div:
            return f"{v / div:.2f} {unit}"
    return f"{v} B"


def print_rows(rows) -> None:
    print(f"\n{'config':<22}{'program':<9}{'arg GiB':>9}{'out GiB':>9}{'temp GiB':>10}"
          f"{'alias GiB':>10}{'code GiB':>9}{'GFLOP':>10}{'GB acc':>9}{'compile s':>10}")  # fmt: skip
    for r in rows:
        m, c = r["memory"], r["cost"]
        fl, ba = c.get("flops"), c.get("bytes accessed")
        print(f"{r['config'][:21]:<22}{r['program']:<9}{_gib(m.get('argument')):>9}"
              f"{_gib(m.get('output')):>9}{_gib(m.get('temp')):>10}{_gib(m.get('alias')):>10}"
              f"{_gib(m.get('generated_code')):>9}"
              f"{('-' if fl is None else f'{fl / 1e9:.2f}'):>10}"
              f"{('-' if ba is None else f'{ba / 1e9:.2f}'):>9}{r['compile_s']:>10.1f}")  # fmt: skip


def print_top(r) -> None:
    top = r.get("top")
    if not top:
        return
    print(f"\n== {r['config']} {r['program']} ({r['module']}): {r['num_allocations']} "
          f"allocations, {r['num_values']} logical buffers, "
          f"{_size(r.get('buffer_total_bytes'))} in all; {r['buffer_assignment_file']}"
          + (" (compiled once already in this run)" if r.get("dump_reused") else ""))  # fmt: skip
    print("largest allocations:")
    for a in top["allocations"]:
        print(
            f"  #{a['index']:<5}{_size(a['size']):>12}  {a['values']:>4} values  {a['kind'][:90]}"
        )
    print("largest logical buffers:")
    for v in top["values"]:
        op = v.get("opcode") or "?"
        if v.get("fused_root"):
            op += f"[{v['fused_root']}]"
        extra = " ".join(a for a in (v.get("attrs") or []) if not a.startswith("kind="))
        print(f"  {_size(v['size']):>11}  {v['shape'][:60]:<60} {v['name']} ({op})")
        print(
            f"  {'':>11}  {v.get('op_name') or '-'}  @ {v.get('source') or '-'}"
            + (f"  {extra}" if extra else "")
        )


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", action="append",
                   help="tokenizer experiment file(s); repeat to probe several "
                        "(default experiments/tokenizer_default.py)")  # fmt: skip
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a config field (each --config), e.g. "
                        "--set tokenizer_train.batch_size=128")  # fmt: skip
    p.add_argument("--programs", default="train,eval",
                   help=f"comma-separated, of {', '.join(ALL_PROGRAMS)}; eval = "
                        f"{','.join(EVAL_PROGRAMS)}")  # fmt: skip
    p.add_argument("--eval-frames", type=int, default=None,
                   help="frames of the padded eval batch: the longest clip evaluated (default "
                        "the synthetic data's longest clip, 200 at 20 fps)")  # fmt: skip
    p.add_argument("--eval-bucket", type=int, default=32,
                   help="evaluate()'s length bucket; encode/decode are probed at --eval-frames "
                        "rounded up to it")  # fmt: skip
    p.add_argument("--eval-chunk", type=int, default=64, help="evaluate()'s clips per metrics call")
    p.add_argument("--eval-clips", type=int, default=500,
                   help="clips in the encode/decode bucket (default: all of the --limit 500 of "
                        "experiments/gpu_session.sh in the largest bucket, the worst case)")  # fmt: skip
    p.add_argument("--top", type=int, default=15, help="largest allocations/buffers to list")
    p.add_argument("--dump", help="XLA dump folder; its buffer assignments are parsed")
    p.add_argument("--out", default="experiments/results/probe_xla_memory.json")
    args = p.parse_args(argv)
    names = []
    for n in args.programs.split(","):
        n = n.strip()
        expand = EVAL_PROGRAMS if n == "eval" else (n,)
        for e in expand:
            if e not in ALL_PROGRAMS:
                p.error(f"--programs: unknown {e!r}; expected {', '.join(ALL_PROGRAMS)} or eval")
            if e not in names:
                names.append(e)
    if args.dump:  # before JAX is imported; per-compile options below cover a running JAX
        args.dump = os.path.abspath(args.dump)
        os.makedirs(args.dump, exist_ok=True)
        flags = f"--xla_dump_to={args.dump} --xla_dump_hlo_as_text"
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {flags}".strip()

    import jax

    from data_pipelines.synthetic.generator import max_clip_frames
    from hvla_jax import config as cfg_lib

    args.run_started = time.time()
    files = args.config or ["experiments/tokenizer_default.py"]
    cfgs = {f: cfg_lib.override(cfg_lib.load_config_file(f), args.set) for f in files}
    dev = jax.devices()[0]
    print(f"device: {dev.device_kind} ({dev.platform}); jax {jax.__version__}; "
          f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")  # fmt: skip
    cache = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)  # a cache hit compiles nothing
    rows, shapes = [], {}
    try:
        for f, cfg in cfgs.items():
            cname = os.path.splitext(os.path.basename(f))[0]
            a = argparse.Namespace(**vars(args))
            if a.eval_frames is None:
                a.eval_frames = max_clip_frames(float(cfg.data.fps))
            progs, shapes[cname] = _programs(names, cfg, a)
            for name, (fn, lower_args) in progs.items():
                print(f"[probe] {cname} {name} {shapes[cname][name]}: compiling", flush=True)
                try:
                    row = probe(name, fn, lower_args, a, cname)
                except Exception as e:  # noqa: BLE001 - the other programs still get probed
                    print(f"[probe] {cname} {name} failed: {e!r}", file=sys.stderr, flush=True)
                    rows.append({"config": cname, "program": name, "error": repr(e)})
                    continue
                row["shapes"] = shapes[cname][name]
                rows.append(row)
                print_rows([row])
                sys.stdout.flush()
    finally:
        jax.config.update("jax_enable_compilation_cache", cache)
    print_rows([r for r in rows if "error" not in r])
    for r in rows:
        print_top(r)
    out = {
        "rows": rows,
        "device": dev.device_kind,
        "platform": dev.platform,
        "jax": jax.__version__,
        "date": datetime.date.today().isoformat(),
        "host": platform.platform(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "args": vars(args),
        "configs": {
            os.path.splitext(os.path.basename(f))[0]: cfg_lib.to_dict(c) for f, c in cfgs.items()
        },  # fmt: skip
    }
    if args.out:
        os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
        with open(args.out, "w") as fh:
            json.dump(out, fh, indent=2)
        print(f"wrote {args.out}")
    return out


if __name__ == "__main__":
    main()
