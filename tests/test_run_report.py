"""``hvla run``'s report: the page links only the media this run wrote, an earlier run's
outputs are cleared, the tracking-error plot marks every termination, and the timings cover
the loading (stubbed models: only the bookkeeping is under test)."""

from __future__ import annotations

import argparse
import json
import os
import time
import types

import numpy as np
import pytest

from hvla_jax import run_commands as rc

REPORT = {
    "instruction": "wave",
    "device": "cpu: cpu",
    "motion": {"model": "text", "frames": 80},
    "retarget": {"keypoint_error_mm_mean": 1.0, "limit_violations": 0},
    "timings_s": {"generate_s": 1.0},
}


def _shown(page: str) -> list[str]:
    return [f for f in rc.MEDIA if f'src="{f}"' in page]


def _touch(folder, names) -> None:
    for f in names:
        open(os.path.join(folder, f), "wb").close()


def test_render_html_shows_only_the_media_this_run_wrote(tmp_path):
    _touch(tmp_path, rc.MEDIA)  # an earlier run's leftovers
    assert _shown(rc.render_html(REPORT, ["motion.npz"])) == []
    assert _shown(rc.render_html(REPORT, ["motion.npz", "motion.gif"])) == ["motion.gif"]
    page = rc.render_html(REPORT, list(rc.MEDIA))
    assert _shown(page) == list(rc.MEDIA)
    assert rc.TIMINGS["generate_s"] in page  # the timings table says what each key covers
    with pytest.raises(TypeError, match="written: expected the names"):
        rc.render_html(REPORT, str(tmp_path))
    with pytest.raises(ValueError, match="written: movie.avi not among"):
        rc.render_html(REPORT, ["movie.avi"])


def _run(monkeypatch, out, *flags):
    """``hvla run`` text only without physics, the model and retargeting stubbed."""
    from hvla_jax import viz
    from hvla_jax.robot import retarget

    def generate(args, image, rng, times=None):
        return (
            np.zeros((5, 3), np.int32),
            np.zeros((20, 15, 3)),
            types.SimpleNamespace(fps=20.0),
            "text",
        )

    def render_clip(clips, path, **kw):
        open(path, "wb").close()

    monkeypatch.setattr(rc, "_generate", generate)
    monkeypatch.setattr(retarget, "retarget", lambda j, fps: types.SimpleNamespace(scale=1.0))
    monkeypatch.setattr(
        retarget, "summarize", lambda res: {"keypoint_error_mm_mean": 1.0, "limit_violations": 0}
    )
    monkeypatch.setattr(viz, "render_clip", render_clip)
    parser = argparse.ArgumentParser()
    rc.add_run_parser(parser.add_subparsers())
    assert rc.run(parser.parse_args(["run", "wave", "--out", out, "--no-physics", *flags])) == 0
    with open(os.path.join(out, "index.html")) as f:
        page = f.read()
    with open(os.path.join(out, "report.json")) as f:
        return page, json.load(f)


@pytest.mark.parametrize("video", [False, True])
def test_run_clears_an_earlier_runs_outputs_and_shows_only_its_own(
    monkeypatch, tmp_path, capsys, video
):
    out = str(tmp_path)
    _touch(out, [*rc.MEDIA, "notes.txt"])  # an earlier run with an image, physics and video
    page, report = _run(monkeypatch, out, *([] if video else ["--no-video"]))
    mine = ["motion.gif"] if video else []
    assert _shown(page) == mine
    assert sorted(os.listdir(out)) == sorted(
        [*mine, "motion.npz", "report.json", "index.html", "notes.txt"]
    )
    assert report["files"] == ["motion.npz", *mine, "report.json", "index.html"]
    assert (
        "removed image.png, motion.gif, rollout.mp4, tracking_error.png" in capsys.readouterr().out
    )
    assert set(report["timings_notes"]) == set(report["timings_s"])


def test_error_plot_marks_a_divergence(monkeypatch, tmp_path):
    """A rollout that went NaN (MujocoStepper raises only ``nan``) is terminated too."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.axes

    marks = []
    axvline = matplotlib.axes.Axes.axvline
    monkeypatch.setattr(
        matplotlib.axes.Axes,
        "axvline",
        lambda self, x, **k: marks.append(x) or axvline(self, x, **k),
    )
    n = 10
    kp = np.zeros((1, n, 15, 3))
    kp[0, 4:] = np.nan
    flags = lambda frames: np.isin(np.arange(n), frames)[None]
    refs = types.SimpleNamespace(keypoints=np.zeros((1, n, 15, 3)), dt=0.02)
    for fall, lost, nan in (([4], [], []), ([], [4], []), ([], [], range(4, n))):
        marks.clear()
        roll = {
            "lengths": [n],
            "keypoints": kp,
            "clips": [0],
            "fall": flags(fall),
            "lost": flags(lost),
            "nan": flags(list(nan)),
        }
        rc._error_plot(str(tmp_path / "err.png"), roll, refs)
        assert marks == [pytest.approx(4 * 0.02)]


LOAD_S, IMAGE_S, CONTROLLER_S = 0.2, 0.3, 0.1


@pytest.fixture
def slow_vision_model(monkeypatch):
    """A vision model whose loading takes LOAD_S and image encoding IMAGE_S."""
    from hvla_jax import vision_commands

    def visual_tokens(images):
        time.sleep(IMAGE_S)
        return "context"

    def load_pair(model, tokenizer):
        time.sleep(LOAD_S)
        lm = types.SimpleNamespace(
            visual_tokens=visual_tokens, vcfg=types.SimpleNamespace(image_size=8)
        )
        return lm, types.SimpleNamespace(fps=20.0, frames_per_token=4)

    monkeypatch.setattr(rc, "is_vision_dir", lambda d: True)
    monkeypatch.setattr(vision_commands, "load_pair", load_pair)
    return argparse.Namespace(
        model="m",
        tokenizer="t",
        time=None,
        controller="ctl",
        seed=0,
        text="x",
        chunk_steps=5,
        max_steps=10,
        temperature=0.7,
        top_k=0,
        top_p=1.0,
        guidance=1.0,
        guidance_steps=0,
    )


def test_load_times_the_model_and_the_image_encoding(slow_vision_model):
    times = {}
    *_, context, _ = rc._load(slow_vision_model, np.zeros((8, 8, 3), np.uint8), times)
    assert context == "context"
    assert LOAD_S <= times["load_s"] < LOAD_S + 0.15
    assert IMAGE_S <= times["image_tokens_s"] < IMAGE_S + 0.15


def test_stream_first_frame_times_count_from_the_request_start(slow_vision_model, monkeypatch):
    """--stream: loading, image encoding and the controller's load come before the stream
    starts its clock; the first-frame times count them, from the request's start."""
    from hvla_jax.control import evaluate as ev
    from hvla_jax.control import ppo, streaming
    from hvla_jax.control import references as R
    from hvla_jax.lm import generation
    from hvla_jax.robot import retarget

    def load_for_eval(d, references):
        time.sleep(CONTROLLER_S)
        return None, None, {"step": 0}

    def track_stream(chunks, tracker):  # the frames come at once, physics takes no time
        t0 = time.perf_counter()
        joints = np.concatenate(list(chunks))
        first = time.perf_counter() - t0
        return {
            "times": {
                "first_frame_s": first,
                "first_step_s": first + 0.01,
                "total_s": first + 0.02,
            },
            "joints": joints,
            "qpos": np.zeros((len(joints), 36)),
            "error_mm": np.zeros(len(joints)),
            "rollout": {},
            "scale": 1.0,
        }

    ctrl = types.SimpleNamespace(env=types.SimpleNamespace(ctrl_dt=0.02))
    monkeypatch.setattr(ppo, "read_config", lambda d: ctrl)
    monkeypatch.setattr(R, "standing_reference", lambda dt: None)
    monkeypatch.setattr(ev, "load_for_eval", load_for_eval)
    monkeypatch.setattr(ev, "tracking_metrics", lambda *a: {})
    monkeypatch.setattr(
        streaming,
        "StreamingTracker",
        lambda *a, **k: types.SimpleNamespace(references=types.SimpleNamespace(dt=0.02)),
    )
    monkeypatch.setattr(streaming, "track_stream", track_stream)
    monkeypatch.setattr(generation, "stream_motion", lambda *a, **k: iter([np.zeros((5, 3))]))
    monkeypatch.setattr(
        generation, "stream_joints", lambda tok, chunks: (np.zeros((20, 15, 3)) for _ in chunks)
    )
    monkeypatch.setattr(retarget, "limit_violations", lambda q: 0)
    times = {}
    start = time.perf_counter() - 0.05  # the request came 0.05 s ago (the condition)
    rc._stream(slow_vision_model, np.zeros((8, 8, 3), np.uint8), None, times, start)
    before = 0.05 + LOAD_S + IMAGE_S + CONTROLLER_S
    assert LOAD_S <= times["load_s"] and IMAGE_S <= times["image_tokens_s"]
    assert CONTROLLER_S <= times["controller_load_s"] < CONTROLLER_S + 0.15
    assert before <= times["stream_start_s"] < before + 0.2
    assert times["first_motion_frame_s"] >= times["stream_start_s"]
    assert times["first_physics_step_s"] == pytest.approx(times["first_motion_frame_s"] + 0.01)
    assert times["stream_total_s"] < 0.1  # the stream alone
    assert times["stream_real_time_factor"] == pytest.approx(1.0 / times["stream_total_s"])
    assert set(times) <= set(rc.TIMINGS)
