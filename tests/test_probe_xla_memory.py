"""experiments/probe_xla_memory.py: XLA's memory figures and the parsed buffer assignment."""

from __future__ import annotations

import json
import os

from experiments import probe_xla_memory as probe

CONFIG = os.path.join(os.path.dirname(__file__), "..", "experiments", "tokenizer_ci_tiny.py")


def test_probe_reports_memory_and_the_largest_buffers(tmp_path, monkeypatch):
    # main() appends its dump flags to XLA_FLAGS; monkeypatch puts the tests' flags back after
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))
    out = tmp_path / "probe.json"
    dump = tmp_path / "dump"
    probe.main(["--config", CONFIG, "--programs", "train,metrics", "--eval-frames", "16",
                "--eval-chunk", "2", "--top", "5", "--dump", str(dump), "--out", str(out)])  # fmt: skip
    rows = {r["program"]: r for r in json.loads(out.read_text())["rows"]}
    assert set(rows) == {"train", "metrics"}
    for name, r in rows.items():
        assert r["memory"]["temp"] > 0 and r["memory"]["argument"] > 0, name
        # the parser found this module's buffer assignment and read buffers out of it: an
        # unrecognised file format would leave these lists empty
        assert os.path.basename(r["buffer_assignment_file"]).startswith("module_"), name
        assert r["module"] in r["buffer_assignment_file"], name
        values = r["top"]["values"]
        assert values and all(v["size"] > 0 for v in values), name
        assert r["top"]["allocations"][0]["size"] > 0, name
        assert values == sorted(values, key=lambda v: -v["size"]), name
        # each buffer is matched to the HLO instruction that defines it
        assert any(v["opcode"] for v in values), name
    # the train step's largest buffer is at least as big as the largest value it reports, and
    # the state is donated (aliased outputs)
    train = rows["train"]
    assert train["top"]["allocations"][0]["size"] >= train["top"]["values"][0]["size"]
    assert train["memory"]["alias"] > 0


def test_buffer_assignment_parser_reads_the_dump_format():
    text = (
        "BufferAssignment:\n"
        "allocation 0: size 524288, maybe-live-out:\n"
        " value: <67 ynn_fusion.1 @0> (size=131072,offset=0): f32[256,128]{1,0}\n"
        " value: <78 compare_convert_fusion{1} @0> (size=524288,offset=0): f32[256,512]{1,0}\n"
        "allocation 1: size 131072, parameter 0, shape |f32[256,128]| at ShapeIndex {}:\n"
        " value: <65 x.1 @0> (size=131072,offset=0): f32[256,128]{1,0}\n"
        "\nTotal bytes used: 655360 (640KiB)\n\nUsed values:\n<65 x.1 @0>\n"
    )
    a = probe.parse_buffer_assignment(text)
    assert [x["size"] for x in a["allocations"]] == [524288, 131072]
    assert a["allocations"][1]["kind"].startswith("parameter 0")
    assert [v["instruction"] for v in a["values"]] == [
        "ynn_fusion.1",
        "compare_convert_fusion",
        "x.1",
    ]
    assert a["total_bytes"] == 655360
    hlo = probe.parse_hlo_instructions(
        '  %compare_convert_fusion = f32[256,512]{1,0} fusion(%reduce.1), kind=kLoop, '
        'calls=%fused_computation.2, metadata={op_name="jit(f)/jit(_one_hot)/eq"}\n'
    )  # fmt: skip
    top = probe.top_buffers(a, hlo, k=1)
    assert top["values"][0]["name"] == "compare_convert_fusion{1}"
    assert top["values"][0]["opcode"] == "fusion"
    assert top["values"][0]["op_name"] == "jit(f)/jit(_one_hot)/eq"
