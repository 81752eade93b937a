"""The hvla command end to end on tiny data the tests write."""

import json
import os
import subprocess
import sys

import numpy as np

from hvla_jax.cli import main
from tests.conftest import turning_walk


def _write_amass(path, joints, fps=60.0):
    np.savez(path, joints=joints, mocap_framerate=np.float64(fps))


def test_synth_then_stats_then_show(tmp_path, capsys):
    out = tmp_path / "synth"
    assert main(["data", "synth", "--num-clips", "12", "--seed", "3", "--out", str(out),
                 "--workers", "1"]) == 0  # fmt: skip
    info = json.loads((out / "info.json").read_text())
    assert info["num_clips"] == 12 and info["source"] == "synthetic"
    assert main(["data", "stats", str(out)]) == 0
    text = capsys.readouterr().out
    assert "clips 12" in text and "segments by family" in text
    gif = tmp_path / "c.gif"
    assert main(["show", f"{out}:2", "--out", str(gif), "--max-frames", "6"]) == 0
    assert gif.stat().st_size > 0
    assert main(["data", "check", str(out)]) == 0


def test_synth_honours_an_experiment_file_and_overrides(tmp_path):
    out = tmp_path / "tiny"
    cfg = os.path.join(os.path.dirname(__file__), "..", "experiments", "synth_ci_tiny.py")
    assert main(["data", "synth", "--config", cfg, "--set", "synth.num_clips=5",
                 "--out", str(out)]) == 0  # fmt: skip
    assert json.loads((out / "info.json").read_text())["num_clips"] == 5


def test_build_keeps_good_files_and_reports_every_bad_one(tmp_path, capsys):
    src = tmp_path / "amass"
    (src / "sub").mkdir(parents=True)
    walk = turning_walk(num_frames=90, fps=60.0)
    _write_amass(src / "good1.npz", walk)
    _write_amass(src / "sub" / "good2.npz", walk[:60])
    np.savez(src / "nofps.npz", joints=walk)
    (src / "trunc.npz").write_bytes((src / "good1.npz").read_bytes()[:200])
    _write_amass(src / "nan.npz", np.where(np.arange(90)[:, None, None] == 5, np.nan, walk))
    out = tmp_path / "ds"
    rc = main(["data", "build", "--source", "amass", "--path", str(src), "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "5 items: 2 good, 3 bad" in text
    for name in ("nofps.npz", "trunc.npz", "nan.npz"):
        assert name in text
    rep = json.loads((out / "report.json").read_text())
    assert sorted(os.path.basename(b["path"]) for b in rep["bad"]) == [
        "nan.npz", "nofps.npz", "trunc.npz"]  # fmt: skip
    assert json.loads((out / "info.json").read_text())["num_clips"] == 2
    # --strict turns any bad file into a failing exit status
    rc = main(["data", "build", "--source", "amass", "--path", str(src), "--out", str(out),
               "--strict"])  # fmt: skip
    assert rc == 1


def test_check_exits_non_zero_on_a_bad_file_and_names_it(tmp_path, capsys):
    good = tmp_path / "good.npz"
    _write_amass(good, turning_walk(num_frames=30, fps=30.0), fps=30.0)
    assert main(["data", "check", str(good)]) == 0
    bad = tmp_path / "bad.npz"
    _write_amass(bad, np.zeros((30, 7, 3)), fps=30.0)
    assert main(["data", "check", str(bad)]) == 1
    assert "bad.npz" in capsys.readouterr().out
    assert main(["data", "check", str(tmp_path)]) == 1  # a folder with one bad file
    junk = tmp_path / "notes.xyz"
    junk.write_text("hello")
    assert main(["data", "check", str(junk)]) == 2
    assert "unknown motion file type" in capsys.readouterr().err


def test_user_errors_print_one_line_without_traceback(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "hvla_jax.cli", "data", "check", str(tmp_path / "missing.bvh")],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "missing.bvh" in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "hvla_jax.cli", "data", "stats", str(tmp_path)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert r.returncode == 2 and "Traceback" not in r.stderr and "missing info.json" in r.stderr


def test_quickstart_runs_on_the_embedded_data(tmp_path):
    out = tmp_path / "qs"
    assert main(["quickstart", "--out", str(out), "--num-clips", "30", "--render", "2"]) == 0
    assert (out / "summary.png").exists()
    assert len(list((out / "clips").glob("*.gif"))) == 2


def test_every_subcommand_prints_its_help():
    # argparse formats help text with %: a bare "95%" in one help made `hvla eval --help` crash
    import argparse

    import pytest

    from hvla_jax.cli import build_parser

    def walk(parser, path):
        yield path, parser
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    yield from walk(sub, [*path, name])

    seen = 0
    for path, parser in walk(build_parser(), []):
        parser.format_help()  # raises on a bad format character
        with pytest.raises(SystemExit) as e:
            main([*path, "--help"])
        assert e.value.code == 0, path
        seen += 1
    assert seen > 20
