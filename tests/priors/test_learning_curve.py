"""scripts/learning_curve.py: the train subsets are whole clips, nested, deterministic, and never val or test."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def lc():
    spec = importlib.util.spec_from_file_location("learning_curve", REPO / "scripts" / "learning_curve.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _entries():
    out = []
    for i in range(12):
        out.append({"clip": f"cmu{i:02d}/{i:02d}_01", "source": f"cmu/{i:02d}/{i:02d}_01.bvh", "split": "train",
                    "frames": 100 + 37 * i, "accepted": True, "file": f"clips/cmu{i:02d}/{i:02d}_01.npz"})
    for i in range(5):
        out.append({"clip": f"reactidle{i:03d}/x", "source": f"reactidle/{i:03d}_acted.bvh", "split": "train",
                    "frames": 600, "accepted": True, "file": f"clips/reactidle{i:03d}/x.npz"})
    out.append({"clip": "deepmimic/walk", "source": "deepmimic/humanoid3d_walk.txt", "split": "train",
                "frames": 300, "accepted": True, "file": "clips/deepmimic/walk.npz"})
    out.append({"clip": "cmu07/07_01", "source": "cmu/07/07_01.bvh", "split": "test", "frames": 300,
                "accepted": True, "file": "clips/cmu07/07_01.npz"})
    out.append({"clip": "cmu09/09_12", "source": "cmu/09/09_12.bvh", "split": "val", "frames": 480,
                "accepted": True, "file": "clips/cmu09/09_12.npz"})
    out.append({"clip": "cmu99/bad", "source": "cmu/99/bad.bvh", "split": "train", "frames": 900,
                "accepted": False, "file": "clips/cmu99/bad.npz"})
    return out


def test_subsets_are_nested_whole_train_clips(lc) -> None:
    e = _entries()
    s = lc.select_subsets(e, [0.25, 0.5, 1.0], seed=0)
    assert s == lc.select_subsets(list(reversed(e)), [1.0, 0.5, 0.25], seed=0)  # deterministic, order-free
    assert set(s[0.25]) < set(s[0.5]) < set(s[1.0])
    train = {x["clip"] for x in e if x["split"] == "train" and x["accepted"] and not x["clip"].startswith("deepmimic")}
    assert set(s[1.0]) == train  # no test, val, rejected or DeepMimic clip
    frames = {x["clip"]: x["frames"] for x in e}
    for src in ("cmu", "reactidle"):  # every source in each subset, about its share of minutes
        total = sum(frames[c] for c in train if c.startswith(src))
        for f in (0.25, 0.5):
            got = sum(frames[c] for c in s[f] if c.startswith(src))
            assert f * total <= got < f * total + max(frames[c] for c in train if c.startswith(src))
    assert s[0.25] != lc.select_subsets(e, [0.25], seed=1)[0.25]  # the seed picks the clips


def test_subset_root_keeps_val_and_chosen(lc, tmp_path) -> None:
    data = tmp_path / "data"
    e = _entries()
    for x in e:
        (data / x["file"]).parent.mkdir(parents=True, exist_ok=True)
        (data / x["file"]).write_bytes(b"x")
    (data / "manifest.json").write_text(json.dumps({"version": 1, "clips": e}))
    chosen = lc.select_subsets(e, [0.25])[0.25]
    root = lc.subset_root(data, chosen, tmp_path / "sub")
    man = json.loads((root / "manifest.json").read_text())
    names = {c["clip"] for c in man["clips"]}
    assert names == set(chosen) | {"cmu09/09_12"}
    assert all((root / c["file"]).is_file() for c in man["clips"])
