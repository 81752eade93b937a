"""The shipped models (hvla_jax/assets/models): they load, fit together, and ``hvla run``
uses them when no model is named."""

import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402

from hvla_jax import shipped  # noqa: E402
from hvla_jax.cli import main  # noqa: E402


def test_shipped_models_load_and_fit_together():
    from hvla_jax.control import ppo
    from hvla_jax.lm.runner import load_lm
    from hvla_jax.tokenizer.runner import load_tokenizer
    from hvla_jax.vision.runner import load_vision_lm

    for name in ("tokenizer", "lm", "vision", "controller"):
        assert shipped.available(name), name
    tok = load_tokenizer(shipped.path("tokenizer"))
    lm = load_lm(shipped.path("lm"))
    vlm = load_vision_lm(shipped.path("vision"))  # checks the LM fingerprint
    assert lm.vocab.num_parts == tok.codebook.shape[0] == 5
    assert lm.vocab.num_codes == tok.codebook.shape[1]
    assert vlm.vocab == lm.vocab
    # The controller drives the env its own config builds (layout checked on load).
    ctl = shipped.path("controller")
    layout = ppo.observation_layout(ppo.read_config(ctl))
    _, params, saved_layout, step = ppo.load_policy(ctl, expected_layout=layout)
    assert saved_layout == layout and step > 0
    with pytest.raises(ValueError, match="shipped model"):
        shipped.path("nope")


def test_hvla_run_defaults_to_the_shipped_models(tmp_path):
    out = str(tmp_path / "scene")
    assert main(["run", "kick the ball", "--scene", "2", "--out", out, "--time", "1s",
                 "--no-video"]) == 0  # fmt: skip
    with open(os.path.join(out, "report.json")) as f:
        rep = json.load(f)
    assert rep["motion"]["model"] == "vision" and rep["motion"]["frames"] == 20
    assert "tracking" in rep  # the shipped controller tracked it in CPU MuJoCo
    out = str(tmp_path / "text")
    assert main(["run", "a person waves", "--out", out, "--time", "1s", "--no-physics",
                 "--no-video"]) == 0  # fmt: skip
    with open(os.path.join(out, "report.json")) as f:
        rep = json.load(f)
    assert rep["motion"]["model"] == "text" and "tracking" not in rep


# full suite only: tests/test_lm_model.py checks guidance on the first steps only
@pytest.mark.slow
def test_hvla_run_guides_the_first_token_steps_only(tmp_path):
    out = str(tmp_path / "guided")
    assert main(["run", "a person waves", "--out", out, "--time", "2s", "--no-physics",
                 "--no-video", "--guidance", "3", "--guidance-steps", "2"]) == 0  # fmt: skip
    with open(os.path.join(out, "report.json")) as f:
        assert json.load(f)["motion"]["frames"] == 40


def test_hvla_run_refuses_negative_guidance_steps(tmp_path, capsys):
    out = str(tmp_path / "guided")
    assert main(["run", "a person waves", "--out", out, "--time", "1s", "--no-physics",
                 "--no-video", "--guidance", "3", "--guidance-steps", "-1"]) == 2  # fmt: skip
    assert "--guidance-steps -1: expected >= 0" in capsys.readouterr().err


def test_generate_commands_refuse_negative_sampling_flags_before_loading(tmp_path, capsys):
    nowhere = str(tmp_path / "nowhere")
    for cmd in (
        ["generate", "a person waves", "--workdir", nowhere, "--tokenizer", nowhere],
        ["lm", "generate", "a person waves", "--workdir", nowhere, "--tokenizer", nowhere],
    ):
        out = ["--out", str(tmp_path / "m.npz")]
        assert main(cmd + out + ["--guidance", "-1"]) == 2
        assert "--guidance -1.0: expected a weight of at least 0" in capsys.readouterr().err
        assert main(cmd + out + ["--guidance", "3", "--guidance-steps", "-2"]) == 2
        assert "--guidance-steps -2: expected >= 0" in capsys.readouterr().err
        assert main(cmd + out + ["--temperature", "-0.5"]) == 2
        assert "--temperature -0.5: expected >= 0 (0 = greedy)" in capsys.readouterr().err


def test_a_vision_adapter_trained_with_cudnn_attention_loads_on_a_cpu(tmp_path):
    """An adapter (and its language model) trained on a GPU with cuDNN attention loads on a
    machine without one, with XLA's attention (the same function)."""
    import shutil

    import jax
    import numpy as np

    from hvla_jax.vision.runner import load_vision_lm

    if jax.default_backend() == "gpu":
        pytest.skip("the fallback is for machines without a GPU")
    for name in ("lm", "vision"):  # the adapter's export.json points at ../lm
        shutil.copytree(shipped.path(name), tmp_path / name)
        with open(tmp_path / name / "config.json") as f:
            saved = json.load(f)
        saved["lm"]["attention_impl"] = "cudnn"
        with open(tmp_path / name / "config.json", "w") as f:
            json.dump(saved, f)
    want = load_vision_lm(shipped.path("vision"))
    got = load_vision_lm(str(tmp_path / "vision"))
    assert got.cfg.attention_impl == "xla"
    for a, b in zip(jax.tree.leaves(got.params), jax.tree.leaves(want.params), strict=True):
        np.testing.assert_array_equal(a, b)
