import json
import os

import numpy as np
import pytest

from data_pipelines.dataset import MotionDataset, read_items_lenient, write_dataset
from hvla_jax import features as F
from hvla_jax.clip import make_clip
from hvla_jax.errors import MotionDataError
from tests.conftest import turning_walk


def _clips(n=6):
    out = []
    for i in range(n):
        j = turning_walk(num_frames=40 + 10 * i, start_yaw=0.3 * i)
        split = "test" if i == 0 else "train"
        caps = [f"walk number {i}"] if i % 2 == 0 else []
        out.append(
            make_clip(j, 20.0, captions=caps, source_id=f"s/{i}", quality="synthetic",
                      meta={"family": "walk", "split_random": split, "segments": [{"a": 1}]})
        )  # fmt: skip
    return out


def test_write_then_read_back_every_clip(tmp_path):
    clips = _clips()
    info = write_dataset(clips, tmp_path / "ds", source="test", fps=20.0, progress=False)
    assert info["num_clips"] == 6 and info["num_frames"] == sum(c.num_frames for c in clips)
    assert info["splits"]["split_random"] == {"test": 1, "train": 5}
    assert info["labeled_clips"] == 3
    ds = MotionDataset(tmp_path / "ds")
    assert len(ds) == 6
    for a, b in zip(clips, ds, strict=True):
        np.testing.assert_array_equal(a.joints, b.joints)
        assert (a.captions, a.source_id, a.quality, a.meta) == (
            b.captions, b.source_id, b.quality, b.meta)  # fmt: skip
    assert ds.indices("test") == [0]
    assert [c.source_id for c in ds.iter_clips("train")] == [f"s/{i}" for i in range(1, 6)]
    # statistics come from the train split only
    feats = [F.extract_features(c.joints, 20.0) for c in clips[1:]]
    ref = F.compute_stats(feats)
    np.testing.assert_allclose(ds.stats.mean, ref.mean, atol=1e-5)
    np.testing.assert_allclose(ds.stats.std, ref.std, rtol=1e-4, atol=1e-5)
    assert ds.stats.count == sum(f.shape[0] for f in feats)


def test_wrong_fps_clip_is_refused(tmp_path):
    clips = _clips(2)
    with pytest.raises(ValueError, match="30.0 fps in a 20.0 fps dataset"):
        write_dataset(
            [clips[0], clips[1].replace(fps=30.0)], tmp_path, source="t", fps=20.0, progress=False
        )


def test_broken_dataset_folders_are_named(tmp_path):
    write_dataset(_clips(3), tmp_path / "ds", source="t", fps=20.0, progress=False)
    (tmp_path / "ds" / "stats.npz").unlink()
    with pytest.raises(MotionDataError, match="missing stats.npz"):
        MotionDataset(tmp_path / "ds")
    write_dataset(_clips(3), tmp_path / "ds2", source="t", fps=20.0, progress=False)
    np.save(tmp_path / "ds2" / "joints.npy", np.zeros((5, 15, 3), np.float32))
    with pytest.raises(MotionDataError, match="holds 5 frames but clips.jsonl indexes"):
        MotionDataset(tmp_path / "ds2")
    with pytest.raises(MotionDataError, match="does not exist"):
        MotionDataset(tmp_path / "nope")


def test_lenient_reading_keeps_good_items_and_reports_every_bad_one():
    def read(item):
        if item.startswith("bad"):
            raise MotionDataError("expected 22 joints, got 3", path=item)
        if item == "crash.npz":
            raise ValueError("something odd")
        return [make_clip(turning_walk(40), 20.0, source_id=item)]

    bad = []
    items = ["a.npy", "bad1.npy", "b.npy", "crash.npz", "bad2.npy"]
    got = list(read_items_lenient(items, read, progress=False, bad=bad))
    assert [c.source_id for c in got] == ["a.npy", "b.npy"]
    assert [b["path"] for b in bad] == ["bad1.npy", "crash.npz", "bad2.npy"]
    assert "expected 22 joints" in bad[0]["error"] and "crash.npz" in bad[1]["error"]


def test_report_json_lists_bad_files(tmp_path):
    report = {"items": 3, "bad": [{"path": "x.bvh", "error": "x.bvh: truncated"}]}
    write_dataset(_clips(2), tmp_path, source="t", fps=20.0, report=report, progress=False)
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rep["bad"][0]["path"] == "x.bvh" and rep["clips_written"] == 2


class _Squares:
    """A picklable step -> batch function (prefetch workers get it by pickle)."""

    def __init__(self, fail_at=None):
        self.fail_at = fail_at

    def __call__(self, step):
        if step == self.fail_at:
            raise ValueError(f"no batch for step {step}")
        return np.full((2, 3), step * step, np.int64)


def test_prefetch_workers_yield_the_steps_in_order_and_surface_errors():
    from data_pipelines.windows import prefetch

    got = list(prefetch(_Squares(), range(3, 20), workers=2))
    assert [int(b[0, 0]) for b in got] == [s * s for s in range(3, 20)]
    with pytest.raises(ValueError, match="no batch for step 7"):
        list(prefetch(_Squares(fail_at=7), range(10), workers=2))
    with pytest.raises(ValueError, match="prefetch workers -1"):
        next(prefetch(_Squares(), range(3), workers=-1))


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return any(line.startswith("State:") and "Z" in line for line in f)  # a zombie
    except FileNotFoundError:
        return True


def _wait_gone(pids, seconds=20.0) -> list[int]:
    import time

    end = time.monotonic() + seconds
    while time.monotonic() < end and not all(_gone(p) for p in pids):
        time.sleep(0.2)
    return [p for p in pids if not _gone(p)]


_KILLED_PARENT = """
import multiprocessing, os, signal, sys
sys.path.insert(0, sys.argv[1])
from data_pipelines.windows import prefetch
from tests.test_dataset import _Squares

if __name__ == "__main__":
    gen = prefetch(_Squares(), range(1000), workers=2)
    next(gen)
    print(" ".join(str(p.pid) for p in multiprocessing.active_children()), flush=True)
    os.kill(os.getpid(), signal.SIGKILL)  # no finally, no atexit
"""


def test_prefetch_workers_leave_with_their_consumer_even_when_it_is_killed(tmp_path):
    import multiprocessing
    import subprocess
    import sys

    from data_pipelines.windows import prefetch

    before = {p.pid for p in multiprocessing.active_children()}
    gen = prefetch(_Squares(), range(1000), workers=2)
    next(gen)
    kids = [p.pid for p in multiprocessing.active_children() if p.pid not in before]
    assert len(kids) == 2
    gen.close()
    assert _wait_gone(kids) == []
    script = tmp_path / "killed.py"
    script.write_text(_KILLED_PARENT)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    res = subprocess.run([sys.executable, str(script), root], capture_output=True, text=True,
                         timeout=120)  # fmt: skip
    pids = [int(p) for p in res.stdout.split()]
    assert len(pids) == 2, res.stderr
    assert _wait_gone(pids) == [], "prefetch workers outlived their killed parent"


def test_prefetched_batches_equal_direct_sampling_and_stop_early(tmp_path):
    from data_pipelines.windows import FeatureWindows, prefetch_batches

    write_dataset(_clips(6), tmp_path / "ds", source="t", fps=20.0, progress=False)
    w = FeatureWindows(MotionDataset(tmp_path / "ds"), window=16)
    got = list(prefetch_batches(w, 3, range(5, 12), 4))
    assert len(got) == 7
    for step, b in zip(range(5, 12), got, strict=True):
        np.testing.assert_array_equal(b, w.batch(3, step, 4))
    gen = prefetch_batches(w, 3, range(1000), 4)
    next(gen)
    gen.close()  # the producer thread must not hang around
    import threading

    assert not any(t.name == "batch-prefetch" and t.is_alive() for t in threading.enumerate())
