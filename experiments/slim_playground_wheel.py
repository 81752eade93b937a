"""Rewrite .whl/playground-*.whl without the terrain textures of robots other than the G1.

A device call carries at most 64 MiB: the tracked tree (~32 MB, the shipped models most of
it), the wheels (~26 MB) and a PPO checkpoint tar (~9 MB) passed it by 0.3 MiB on 2026-12-24.
Playground's wheel holds the same 1.6 MB ``rocky_texture.png`` four times (G1, Go1, T1,
Berkeley Humanoid rough-terrain scenes); only the G1's is read here (our env and
``G1JoystickFlatTerrain``, the benchmark's baseline). Dropping the other three saves 4.9 MB.
Python modules and metadata stay, so every Playground import works; only those three robots'
rough-terrain scenes would fail to load. The original is kept in ``runs/wheels_orig/`` (git
ignores ``runs/``; inside ``.whl`` it would travel with every call).

    python experiments/slim_playground_wheel.py            # .whl/playground-*.whl in place
"""

from __future__ import annotations

import argparse
import base64
import glob
import hashlib
import os
import shutil
import sys
import zipfile

DROP_PREFIXES = tuple(
    f"mujoco_playground/_src/locomotion/{robot}/xmls/assets/rocky_texture.png"
    for robot in ("berkeley_humanoid", "go1", "t1")
)


def slim(path: str, keep: str) -> tuple[int, int]:
    """Rewrite the wheel at ``path``, its original kept in folder ``keep``; returns (bytes
    before, bytes after)."""
    os.makedirs(keep, exist_ok=True)
    orig = os.path.join(keep, os.path.basename(path))
    with zipfile.ZipFile(path) as z:
        whole = any(n.startswith(DROP_PREFIXES) for n in z.namelist())
    if whole or not os.path.exists(orig):  # a wheel fetched again replaces the kept one
        shutil.copy2(path, orig)
    tmp = path + ".tmp"
    with zipfile.ZipFile(orig) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        names = [n for n in src.namelist() if not n.startswith(DROP_PREFIXES)]
        record = next((n for n in names if n.endswith(".dist-info/RECORD")), None)
        for n in names:
            if n != record:
                dst.writestr(src.getinfo(n), src.read(n))
        if record is not None:  # the RECORD lists only what the wheel still holds
            rows = []
            for line in src.read(record).decode().splitlines():
                name = line.split(",", 1)[0]
                if name and not name.startswith(DROP_PREFIXES):
                    rows.append(line)
            dst.writestr(record, "\n".join(rows) + "\n")
    os.replace(tmp, path)
    return os.path.getsize(orig), os.path.getsize(path)


def _check(path: str) -> None:
    """Every file the RECORD lists is in the wheel with its recorded hash."""
    with zipfile.ZipFile(path) as z:
        record = next(n for n in z.namelist() if n.endswith(".dist-info/RECORD"))
        for line in z.read(record).decode().splitlines():
            name, digest, _ = line.rsplit(",", 2)
            if not digest:
                continue
            algo, want = digest.split("=", 1)
            try:
                data = z.read(name)
            except KeyError:
                raise SystemExit(f"{path}: {name} is listed in its RECORD but missing") from None
            got = base64.urlsafe_b64encode(hashlib.new(algo, data).digest()).rstrip(b"=")
            if got.decode() != want:
                raise SystemExit(f"{path}: {name} does not match its RECORD hash")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--wheels", default=".whl", help="the folder of device wheels")
    ap.add_argument("--keep", default="runs/wheels_orig", help="where the originals are kept")
    args = ap.parse_args(argv)
    found = sorted(glob.glob(os.path.join(args.wheels, "playground-*.whl")))
    if not found:
        print(f"{args.wheels}: no playground-*.whl (../shared/tools/device-wheels.sh fetches it)",
              file=sys.stderr)  # fmt: skip
        return 2
    for path in found:
        before, after = slim(path, args.keep)
        _check(path)
        print(f"{path}: {before / 1e6:.1f} MB -> {after / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
