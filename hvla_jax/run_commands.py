"""``hvla run``: words (and an egocentric image) to a G1 physics rollout, with a report.

    hvla run "kick the ball" --scene 3 --model runs/vision --tokenizer runs/tok \
        --controller runs/ctl --out out/run

Stages, each timed:

1. the condition: ``--image FILE``, or ``--scene SEED`` (a vision-task scene, rendered from the
   G1's head camera; its task from ``--task`` or inferred from the instruction's words), or
   none (text only);
2. motion tokens from the model (a vision adapter's work directory when there is an image,
   else a language-motion model's; grammar-constrained, ``--time`` fixes the length), decoded
   by the motion tokenizer to 15-joint motion;
3. retargeting to the G1 (Adam IK; keypoint error and limit violations);
4. the tracking controller in physics (CPU MuJoCo by default, ``--sim mjx``), from the first
   retargeted frame (``--controller``; skipped without one);
5. the report in ``--out``: ``index.html`` (the image, the generated motion, the physics
   rollout beside its reference, the metrics, a tracking-error plot) and ``report.json``.

The report shows only files this run wrote (``report.json``'s ``files``); this run's output
names (:data:`OUTPUTS`) left in ``--out`` by an earlier run are removed first, with a note on
the console. ``timings_s`` in the report holds the keys of :data:`TIMINGS`, each described
there (and in the page's timings table); a key is there only when its stage ran.

With a scene, the task's success criterion is applied to the generated motion and to the
robot's simulated keypoints (mapped back to human scale by the retargeting's trajectory scale,
since the scene is laid out for the human-scale motion the model speaks).
"""

from __future__ import annotations

import argparse
import html
import itertools
import json
import os
import time
from typing import Any

import numpy as np

from hvla_jax.commands import check_sampling_args

# What this command may write to --out: the media (written only when their stage runs), then
# the data and the page (always).
MEDIA = ("image.png", "motion.gif", "rollout.mp4", "tracking_error.png")
OUTPUTS = (*MEDIA, "motion.npz", "report.json", "index.html")

# report["timings_s"]: what each key covers. The request clock starts as the stages start
# (after the arguments are checked), at the start of condition_s.
TIMINGS = {
    "condition_s": "the condition: the scene rendered or the image read, and saved (~0 without)",
    "load_s": "reading the model and the motion tokenizer from disk",
    "image_tokens_s": "a vision model's image encoding to visual tokens, compile included",
    "generate_s": "without --stream: load_s + image_tokens_s + generating the motion tokens "
    "and decoding them to joints",
    "retarget_s": "without --stream: retargeting the whole clip to the G1",
    "physics_s": "without --stream: loading the controller and the physics rollout",
    "controller_load_s": "--stream: loading the controller and building the streaming tracker",
    "stream_start_s": "--stream: the request clock when the stream started (after loading: "
    "condition_s + load_s + image_tokens_s + controller_load_s and a little bookkeeping)",
    "first_motion_frame_s": "--stream: request clock at the first motion frame (includes "
    "stream_start_s; the stream's own share is first_motion_frame_s - stream_start_s)",
    "first_physics_step_s": "--stream: request clock at the end of the first control step "
    "(includes stream_start_s)",
    "stream_total_s": "--stream: the stream alone, from its start to the rollout's end "
    "(generation, decoding, retargeting and physics; loading excluded)",
    "stream_real_time_factor": "--stream: motion seconds / stream_total_s (loading excluded)",
    "render_s": "the media: motion.gif, and with physics rollout.mp4 and tracking_error.png",
}


def add_run_parser(sub) -> None:
    r = sub.add_parser(
        "run", help="instruction (+ image) -> motion -> G1 physics rollout -> report"
    )
    r.add_argument("text", help='what the robot should do, e.g. "kick the ball"')
    cond = r.add_mutually_exclusive_group()
    cond.add_argument("--image", help="an egocentric RGB image (.png/.jpg/.npy)")
    cond.add_argument(
        "--scene", type=int, help="render vision-task scene SEED from the head camera"
    )
    r.add_argument("--task", help="the scene's task (default: inferred from the instruction)")
    r.add_argument("--model",
                   help="a vision adapter's directory (with an image) or a language-motion "
                        "model's (text only); default: the shipped one "
                        "(hvla_jax/assets/models/vision or lm)")  # fmt: skip
    r.add_argument("--tokenizer", help="the motion tokenizer's directory (default: shipped)")
    r.add_argument("--controller", help="the tracking controller's directory (default: shipped)")
    r.add_argument("--no-physics", action="store_true", help="stop after retargeting")
    r.add_argument("--stream", action="store_true",
                   help="generate in chunks handed to retargeting and the controller as they "
                        "arrive (per-frame retargeting, no whole-clip pass)")  # fmt: skip
    r.add_argument("--chunk-steps", type=int, default=5, help="token steps per streamed chunk")
    r.add_argument("--out", required=True, help="folder for index.html, report.json and media")
    r.add_argument("--time", help="duration, e.g. 4s or 80f")
    r.add_argument("--sim", choices=["mujoco", "mjx"], default="mujoco")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--temperature", type=float, default=0.7,
                   help="sampling temperature (0 = greedy); 0.7 gave the shipped model "
                        "its lowest FID (RESULTS.md)")  # fmt: skip
    r.add_argument("--top-k", type=int, default=0)
    r.add_argument("--top-p", type=float, default=1.0)
    r.add_argument("--guidance", type=float, default=1.0,
                   help="caption guidance weight w (1 = off): log p(no caption) + w * (log p(prompt) "
                        "- log p(no caption)); twice the decoding work")  # fmt: skip
    r.add_argument("--guidance-steps", type=int, default=0,
                   help="caption guidance on the first N token steps only (0 = every step)")  # fmt: skip
    r.add_argument("--max-steps", type=int, default=50, help="token steps (4 frames each)")
    r.add_argument("--no-video", action="store_true", help="skip the rendered media")


def infer_task(text: str) -> str:
    """The vision task whose phrasings share the most words with ``text``.

    A phrasing scores the share of its words (less "the", "a", "to") that ``text`` has outside
    its object noun phrases (:func:`hvla_jax.vision.tasks.noun_phrases`); a task scores its
    best phrasing. Ties go, in turn, to a task that can target the object that
    ``text`` names (:func:`hvla_jax.vision.tasks.mentioned_kinds`), then to the task whose
    matched words come last in ``text``: in "look at the person and wave" or "turn to the
    ball and kick it" the first act leads up to the last, which is the task (every task
    starts by turning to its target)."""
    import re

    from hvla_jax.vision import scenes as vscenes
    from hvla_jax.vision import tasks as vtasks

    seq = re.findall(r"[a-z]+", text.lower())
    phrases = vtasks.noun_phrases(text)
    for a, b, _ in phrases:  # "the hurdle" is the object, not the verb "hurdle"
        seq[a:b] = [""] * (b - a)
    words = set(seq) - {""}
    last = {w: i for i, w in enumerate(seq)}  # each word's last position
    kinds = {kind for _, _, kind in phrases}
    best, key = None, (0.0,)
    for task in vtasks.TASKS:
        fits = bool(kinds & set(vscenes.LAYOUTS[task].kinds))
        for p in vtasks.PHRASINGS[task]:
            pw = set(re.findall(r"[a-z]+", p.replace("{obj}", "").lower())) - {"the", "a", "to"}
            common = words & pw
            k = (len(common) / max(len(pw), 1), fits, max((last[w] for w in common), default=-1))
            if k[0] > 0.0 and k > key:
                best, key = task, k
    if best is None:
        raise ValueError(
            f"--task: cannot tell the task of {text!r}; pass one of {', '.join(vtasks.TASKS)}"
        )
    return best


def check_scene_kind(text: str, scene) -> None:
    """Refuse a scene whose target is not an object that ``text`` names (when it names any):
    the criterion judges the motion against the scene's target, so "turn to the ball" on a
    scene whose target is the marker would be judged against the marker."""
    from hvla_jax.vision import scenes as vscenes
    from hvla_jax.vision import tasks as vtasks

    named = vtasks.mentioned_kinds(text)
    kind = scene.target.kind
    if not named or kind in named:
        return
    want = named[0]
    if want not in vscenes.LAYOUTS[scene.task].kinds:
        raise ValueError(
            f"--task: {scene.task} scenes target the {' or '.join(vscenes.LAYOUTS[scene.task].kinds)}"
            f", but {text!r} names the {want}; pass a --task whose target can be the {want}, or "
            "reword the instruction"
        )
    later = (s for s in range(scene.seed + 1, scene.seed + 2000)
             if vscenes.sample_scene(scene.task, s).target.kind == want)  # fmt: skip
    seeds = list(itertools.islice(later, 3))
    raise ValueError(
        f"--scene: {scene.task} scene {scene.seed}'s target is the {kind}, but {text!r} names "
        f"a {want}; pass a --scene whose target is a {want} (e.g. "
        f"{', '.join(map(str, seeds))}) or name the {kind} in the instruction"
    )


def is_vision_dir(workdir: str) -> bool:
    """Whether a work (or exported) directory holds a vision adapter."""
    from hvla_jax.shipped import model_kind

    return model_kind(workdir) == "vision"


def _load(args, image, times: dict | None = None):
    """(model, tokenizer, model kind, decoding context, token steps or None). ``times`` gets
    ``load_s`` (model and tokenizer read) and, for a vision model, ``image_tokens_s`` (the
    image encoded, waited for)."""
    import jax

    from hvla_jax.lm import conditions as C

    times = {} if times is None else times
    t = time.perf_counter()
    vision = is_vision_dir(args.model)
    if image is not None and not vision:
        raise ValueError(
            f"--model {args.model}: a language-motion model cannot see an image; pass a vision "
            "adapter's work directory (hvla vision train) or drop --image/--scene"
        )
    if vision:
        from hvla_jax.vision_commands import load_pair

        lm, tok = load_pair(args.model, args.tokenizer)
    else:
        from hvla_jax.lm_commands import _load_pair

        lm, tok = _load_pair(argparse.Namespace(workdir=args.model, tokenizer=args.tokenizer))
    times["load_s"] = time.perf_counter() - t
    steps = None
    if args.time:
        seconds, frames = C.parse_duration(args.time)
        n = frames if frames is not None else int(round(seconds * tok.fps))
        steps = max(1, -(-n // tok.frames_per_token))
    context = None
    if vision:
        t = time.perf_counter()
        img = image
        if img is None:
            from hvla_jax.vision.runner import blank_images

            img = blank_images(1, lm.vcfg.image_size)[0]
        context = jax.block_until_ready(lm.visual_tokens(img[None]))
        times["image_tokens_s"] = time.perf_counter() - t
    return lm, tok, ("vision" if vision else "text"), context, steps


def _sampling(args, steps) -> dict:
    return dict(max_steps=steps or args.max_steps, min_steps=steps or 1,
                temperature=args.temperature, top_k=args.top_k, top_p=args.top_p,
                guidance=args.guidance, guidance_steps=args.guidance_steps)  # fmt: skip


def _generate(args, image, rng, times: dict | None = None):
    """(motion tokens [T', P], joints [T, 15, 3], tokenizer, model kind); ``times`` as
    :func:`_load`'s."""
    from hvla_jax.lm import generation
    from hvla_jax.tokenizer import api

    lm, tok, kind, context, steps = _load(args, image, times)
    (answer,) = generation.generate_answers(
        lm, [generation.caption_prompt(args.text)], rng, kind="motion", context=context,
        **_sampling(args, steps),
    )  # fmt: skip
    tokens = generation.answer_to_motion(lm, answer)
    return tokens, api.decode(tok, tokens), tok, kind


def _stream(args, image, rng, times: dict, start: float | None = None):
    """Generation, retargeting and physics as one stream: token chunks -> frames the decoder
    will not change -> per-frame retargeting -> the controller, which steps as soon as the
    frames it looks ahead at exist. Returns (tokens, joints, tokenizer, kind, retarget
    summary, trajectory scale, rollout, references, tracking metrics).

    ``times`` gets the ``--stream`` keys of :data:`TIMINGS`: ``load_s``, ``image_tokens_s``,
    ``controller_load_s``, then ``first_motion_frame_s`` and ``first_physics_step_s`` on the
    request clock that started at ``start`` (a ``time.perf_counter()``; default: this call),
    so they include the loading; ``stream_total_s`` and ``stream_real_time_factor`` cover the
    stream alone."""
    from hvla_jax.control import evaluate as ev
    from hvla_jax.control import ppo
    from hvla_jax.control import references as R
    from hvla_jax.control.streaming import StreamingTracker, track_stream
    from hvla_jax.lm import generation
    from hvla_jax.robot import retarget

    start = time.perf_counter() if start is None else start
    lm, tok, kind, context, steps = _load(args, image, times)
    opts = _sampling(args, steps)
    fps = float(tok.fps)
    t = time.perf_counter()
    cfg = ppo.read_config(args.controller)
    max_frames = opts["max_steps"] * tok.frames_per_token
    standing = R.standing_reference(dt=cfg.env.ctrl_dt)
    env, policy, info = ev.load_for_eval(args.controller, references=standing)
    tracker = StreamingTracker(env, policy, max_frames=max_frames, fps=fps, seed=args.seed)
    times["controller_load_s"] = time.perf_counter() - t
    token_chunks = []

    def tokens_as_they_come():
        for c in generation.stream_motion(lm, generation.caption_prompt(args.text), rng,
                                          chunk_steps=args.chunk_steps, context=context,
                                          **opts):  # fmt: skip
            token_chunks.append(c)
            yield c

    # track_stream's times run from its call; the request's from ``start``
    begun = time.perf_counter() - start
    out = track_stream(generation.stream_joints(tok, tokens_as_they_come()), tracker)
    t = out["times"]
    times.update(stream_start_s=begun, first_motion_frame_s=begun + t["first_frame_s"],
                 first_physics_step_s=begun + t["first_step_s"],
                 stream_total_s=t["total_s"])  # fmt: skip
    joints, qpos, err, rollout = out["joints"], out["qpos"], out["error_mm"], out["rollout"]
    refs = tracker.references
    summary = {"frames": int(len(qpos)), "keypoint_error_mm_mean": float(err.mean()),
               "keypoint_error_mm_p95": float(np.percentile(err, 95)),
               "keypoint_error_mm_max": float(err.max()),
               "limit_violations": int(retarget.limit_violations(qpos)),
               "solver": "streaming (per frame, no whole-clip pass)"}  # fmt: skip
    metrics = ev.tracking_metrics(rollout, refs, 1.0 / refs.dt)
    metrics.update(sim="mujoco", policy_env_steps=int(info["step"]), streamed=True)
    times["stream_real_time_factor"] = len(joints) / fps / t["total_s"]
    tokens = np.concatenate(token_chunks)
    return tokens, joints, tok, kind, summary, out["scale"], rollout, refs, metrics


def resolve_models(args: argparse.Namespace) -> None:
    """Fill --model / --tokenizer / --controller left out with the shipped models
    (:mod:`hvla_jax.shipped`); --no-physics drops the controller."""
    from hvla_jax import shipped

    if args.model is None:
        args.model = shipped.path("vision" if (args.image or args.scene is not None) else "lm")
    if args.tokenizer is None:
        args.tokenizer = shipped.path("tokenizer")
    if args.no_physics:
        args.controller = None
    elif args.controller is None and shipped.available("controller"):
        args.controller = shipped.path("controller")


def run(args: argparse.Namespace) -> int:
    import jax

    from hvla_jax import viz
    from hvla_jax.robot import retarget

    check_sampling_args(args)
    resolve_models(args)
    if args.stream and not args.controller:
        raise ValueError("--stream: streams into the controller; give --controller (or ship one)")
    if args.stream and args.sim != "mujoco":
        raise ValueError(f"--stream: the streaming tracker runs CPU MuJoCo, not --sim {args.sim}")
    os.makedirs(args.out, exist_ok=True)
    stale = clear_outputs(args.out)
    if stale:
        print(f"--out {args.out}: removed {', '.join(stale)} left by an earlier run")
    written: list[str] = []  # the files of --out this run wrote, in order
    times: dict[str, float] = {}
    report: dict[str, Any] = {"instruction": args.text, "seed": args.seed}
    start = t = time.perf_counter()  # the request clock (TIMINGS)

    scene, image = None, None
    if args.scene is not None:
        from hvla_jax.vision import scenes

        task = args.task or infer_task(args.text)
        scene = scenes.sample_scene(task, args.scene)
        check_scene_kind(args.text, scene)
        size = _image_size(args.model)
        with scenes.Renderer(size, size) as r:
            image = r.render(scene)
        report["scene"] = {"task": task, "seed": args.scene, **scene.to_dict()}
    elif args.image:
        from hvla_jax.vision_commands import load_image

        image = load_image(args.image, _image_size(args.model))
    if image is not None:
        _save_png(os.path.join(args.out, "image.png"), image)
        written.append("image.png")
    times["condition_s"] = time.perf_counter() - t

    streamed = None
    if args.stream and args.controller:
        streamed = _stream(args, image, jax.random.PRNGKey(args.seed), times, start)
        tokens, joints, tok, kind = streamed[:4]
    else:
        t = time.perf_counter()
        tokens, joints, tok, kind = _generate(args, image, jax.random.PRNGKey(args.seed), times)
        times["generate_s"] = time.perf_counter() - t
    fps = float(tok.fps)
    np.savez(os.path.join(args.out, "motion.npz"), joints=joints, tokens=tokens, fps=fps,
             text=args.text)  # fmt: skip
    written.append("motion.npz")
    report["motion"] = {"model": kind, "token_steps": int(len(tokens)),
                        "frames": int(len(joints)), "seconds": len(joints) / fps}  # fmt: skip

    if streamed is None:
        t = time.perf_counter()
        res = retarget.retarget(joints, fps)
        report["retarget"] = retarget.summarize(res)
        scale = float(np.asarray(res.scale))
        times["retarget_s"] = time.perf_counter() - t
    else:
        report["retarget"], scale = streamed[4], streamed[5]
    report["retarget"]["trajectory_scale"] = scale

    if scene is not None:
        from hvla_jax.vision import tasks as vtasks

        ok, details = vtasks.success(scene, joints, fps)
        report["task_success_motion"] = {"success": bool(ok), **_floats(details)}

    rollout = refs = None
    if args.controller:
        if streamed is None:
            t = time.perf_counter()
            rollout, refs, metrics = _track(args, np.asarray(res.qpos), fps)
            times["physics_s"] = time.perf_counter() - t
        else:
            rollout, refs, metrics = streamed[6:]
        report["tracking"] = metrics
        if scene is not None:
            kp = tracked_keypoints(rollout, 0, scale, joints)
            if kp is None:
                report["task_success_physics"] = {"success": False, "terminated": True}
            else:
                ok, details = vtasks.success(scene, kp, 1.0 / refs.dt)
                report["task_success_physics"] = {"success": bool(ok), **_floats(details)}

    if not args.no_video:
        t = time.perf_counter()
        viz.render_clip([joints], os.path.join(args.out, "motion.gif"), fps=fps,
                        titles=[args.text])  # fmt: skip
        written.append("motion.gif")
        if rollout is not None:
            from hvla_jax.control.rollout import save_rollout_video

            save_rollout_video(os.path.join(args.out, "rollout.mp4"), rollout, refs, 0)
            written.append("rollout.mp4")
            _error_plot(os.path.join(args.out, "tracking_error.png"), rollout, refs)
            written.append("tracking_error.png")
        times["render_s"] = time.perf_counter() - t
    report["timings_s"] = times
    report["timings_notes"] = {k: TIMINGS[k] for k in times}
    dev = jax.devices()[0]
    report["device"] = f"{dev.platform}: {dev.device_kind}"
    report["files"] = [*written, "report.json", "index.html"]
    with open(os.path.join(args.out, "report.json"), "w") as f:
        json.dump(report, f, indent=2)
    with open(os.path.join(args.out, "index.html"), "w") as f:
        f.write(render_html(report, written))
    print(_summary(report))
    print(f"wrote {os.path.join(args.out, 'index.html')} and report.json")
    return 0


def clear_outputs(out_dir: str) -> list[str]:
    """Remove the files of :data:`OUTPUTS` in ``out_dir`` (an earlier run's: a run writes its
    media only when their stages run, so leftovers would not match this run's report);
    returns the names removed. Other files are left alone."""
    removed = []
    for name in OUTPUTS:
        path = os.path.join(out_dir, name)
        if os.path.isfile(path) or os.path.islink(path):
            os.remove(path)
            removed.append(name)
    return removed


def to_human_scale(keypoints: np.ndarray, scale: float, human_joints: np.ndarray) -> np.ndarray:
    """The G1's keypoints in the human motion's frame and size: the inverse of the
    retargeting's normalisation (:func:`hvla_jax.robot.retarget.scale_to_g1`: planar root
    trajectory times ``scale``, the lowest ankle put at the G1's ankle height)."""
    from hvla_jax import skeleton
    from hvla_jax.robot import g1

    low = float(np.asarray(human_joints)[:, list(skeleton.FEET), 2].min())
    kp = np.asarray(keypoints, np.float32)
    return np.concatenate(
        [kp[..., :2] / scale, (kp[..., 2:] - g1.ANKLE_HEIGHT) / scale + low], axis=-1
    )


def tracked_keypoints(rollout, index: int, scale: float, human_joints) -> np.ndarray | None:
    """Clip ``index``'s simulated keypoints at human scale, or None when the robot fell, lost
    track or went NaN before the clip's end (then the task was not done in physics)."""
    n = int(rollout["lengths"][index])
    failed = (rollout["fall"][index] | rollout["lost"][index] | rollout["nan"][index])[:n]
    if failed.any():
        return None
    return to_human_scale(rollout["keypoints"][index][:n], scale, human_joints)


def _track(args, qpos: np.ndarray, fps: float):
    from hvla_jax.control import evaluate as ev
    from hvla_jax.control import ppo
    from hvla_jax.control import references as R

    cfg = ppo.read_config(args.controller)
    refs = R.make_reference_set([qpos], fps, dt=cfg.env.ctrl_dt,
                                min_frames=int(max(cfg.env.lookahead)) + 2)  # fmt: skip
    env, policy, info = ev.load_for_eval(args.controller, references=refs)
    roll = (ev.rollout_mujoco if args.sim == "mujoco" else ev.rollout_mjx)(
        env, policy, seed=args.seed
    )
    metrics = ev.tracking_metrics(roll, env.references, 1.0 / refs.dt)
    metrics["sim"] = args.sim
    metrics["policy_env_steps"] = int(info["step"])
    return roll, env.references, metrics


def _image_size(workdir: str) -> int:
    from hvla_jax.checkpoint import load_config_json

    return int(load_config_json(workdir).get("vision", {}).get("image_size", 96))


def _floats(d: dict) -> dict:
    return {k: (float(v) if isinstance(v, (int, float, np.floating, np.integer)) else v)
            for k, v in d.items()}  # fmt: skip


def _save_png(path: str, image: np.ndarray) -> None:
    import matplotlib.image as mpimg

    mpimg.imsave(path, np.asarray(image, np.uint8))


def _error_plot(path: str, rollout, refs) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = int(rollout["lengths"][0])
    kp = np.asarray(rollout["keypoints"][0][:n])
    ref = np.asarray(refs.keypoints)[int(rollout["clips"][0]), :n]
    err = np.linalg.norm(kp - ref, axis=-1).mean(-1) * 1000.0
    t = np.arange(n) * refs.dt
    fig, ax = plt.subplots(figsize=(6, 2.6))
    ax.plot(t, err)
    failed = np.flatnonzero((rollout["fall"][0] | rollout["lost"][0] | rollout["nan"][0])[:n])
    if len(failed):
        ax.axvline(t[failed[0]], color="r", ls="--", label="terminated")
        ax.legend()
    ax.set_xlabel("time (s)")
    ax.set_ylabel("keypoint error (mm)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _summary(report: dict) -> str:
    lines = [f"instruction: {report['instruction']!r} ({report['motion']['model']} model)"]
    if "scene" in report:
        lines.append(f"scene: {report['scene']['task']} #{report['scene']['seed']}")
    m = report["motion"]
    lines.append(f"motion: {m['token_steps']} token steps, {m['seconds']:.1f} s")
    r = report["retarget"]
    lines.append(f"retarget: {r['keypoint_error_mm_mean']:.1f} mm mean keypoint error, "
                 f"{r['limit_violations']} limit violations")  # fmt: skip
    if "tracking" in report:
        k = report["tracking"]
        lines.append(f"physics ({k['sim']}): MPJPE {k['mpjpe_mm']:.0f} mm, tracked "
                     f"{100 * k['tracked_fraction']:.0f}% of frames, "
                     f"{'no fall' if k['fall_rate'] == 0 else 'fell'}")  # fmt: skip
    for key in ("task_success_motion", "task_success_physics"):
        if key in report:
            lines.append(f"{key}: {report[key]['success']}")
    lines.append("timings: " + ", ".join(f"{k} {v:.1f}" for k, v in report["timings_s"].items()))
    return "\n".join(lines)


def render_html(report: dict, written) -> str:
    """A self-contained page (media by relative path) for a run's report. ``written``: the
    names of the files the run wrote to its folder; only the :data:`MEDIA` among them are
    shown (a file of an earlier run in the same folder is not this run's)."""
    if isinstance(written, (str, os.PathLike)):
        raise TypeError(
            f"written: expected the names of the files this run wrote (a list), got the "
            f"path {os.fspath(written)!r}"
        )
    written = set(written)
    unknown = written - set(OUTPUTS)
    if unknown:
        raise ValueError(
            f"written: {', '.join(sorted(unknown))} not among the run's outputs "
            f"({', '.join(OUTPUTS)})"
        )

    def media(name, tag):
        if name not in written:
            return ""
        if tag == "video":
            return f'<figure><video src="{name}" controls loop autoplay muted width="480"></video><figcaption>{name}</figcaption></figure>'
        return f'<figure><img src="{name}" style="max-width:480px;image-rendering:pixelated" width="240"><figcaption>{name}</figcaption></figure>'

    def table(d, notes=None):
        def note(k):
            return f"<td>{html.escape(notes.get(k, ''))}</td>" if notes is not None else ""

        rows = "".join(
            f"<tr><td>{html.escape(str(k))}</td><td>{html.escape(_fmt(v))}</td>{note(k)}</tr>"
            for k, v in d.items()
            if not isinstance(v, (dict, list))
        )
        return f"<table>{rows}</table>"

    sections = []
    for key, title in (("scene", "Scene"), ("motion", "Generated motion"),
                       ("retarget", "Retargeting to the G1"), ("tracking", "Physics rollout"),
                       ("task_success_motion", "Task success: generated motion"),
                       ("task_success_physics", "Task success: physics"),
                       ("timings_s", "Timings (s)")):  # fmt: skip
        if key in report:
            notes = TIMINGS if key == "timings_s" else None
            sections.append(f"<h2>{title}</h2>{table(report[key], notes)}")
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>hvla run</title>
<style>body{{font-family:sans-serif;margin:2em}}td{{padding:2px 12px}}figure{{display:inline-block}}</style>
</head><body><h1>{html.escape(report["instruction"])}</h1><p>{html.escape(report["device"])}</p>
{media("image.png", "img")}{media("motion.gif", "img")}{media("rollout.mp4", "video")}
{media("tracking_error.png", "img")}
{"".join(sections)}
<p>Data: <a href="report.json">report.json</a>, <a href="motion.npz">motion.npz</a></p></body></html>
"""


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)
