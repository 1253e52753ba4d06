"""Evaluators of a ``bvh-folder`` dataset: the skeleton travels in the file, cache keys per root.

On real files: the clips of ../shared/data/bandai-namco-1-sample copied into plain folders
(no JSON, no cfg/), labelled by a file-name pattern. The whole train-evaluator -> evaluate
path through the command line is in the slow test tests/motion/data/test_own_data.py.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import DATA, ROOT

from flowkit_motion.cli import main
from flowkit_motion.data import MotionSamples, get_skeleton, load_dataset, read_bvh
from flowkit_motion.data.bandai import BANDAI_1, BANDAI_2, PREPROCESS_VERSION, default_root
from flowkit_motion.eval import ActionRecognizer, MotionEvaluator, cached_path, evaluate_samples
from flowkit_motion.eval.registry import train_and_save_evaluator
from flowkit_motion.eval.train import RECIPE_VERSION

SAMPLE = DATA / "bandai-namco-1-sample"
PATTERN = r"dataset-1_(?P<label>[^_]+)_"
SHIPPED = ROOT / "flowkit_motion" / "pretrained" / "bandai-namco-2" / "evaluators" / "action.pt"

pytestmark = pytest.mark.skipif(not (SAMPLE / "data").is_dir(), reason="the dataset-1 sample is not in ../shared/data")


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> dict[str, Path]:
    """Two copies of the 22 real clips (same names, sizes and times: one parse serves both) and a cache."""
    base = tmp_path_factory.mktemp("folders")
    out = {"cache": base / "cache"}
    for name in ("a", "b"):
        d = base / name
        d.mkdir()
        for f in sorted((SAMPLE / "data").glob("*.bvh")):
            shutil.copy2(f, d / f.name)
        out[name] = d
    return out


@pytest.fixture()
def cache(folders, monkeypatch) -> Path:
    monkeypatch.setenv("FLOWKIT_CACHE", str(folders["cache"]))
    return folders["cache"]


@pytest.fixture(scope="module")
def trained(folders) -> tuple[MotionEvaluator, Path]:
    """A one-epoch evaluator of folder a (the recipe, cut short), saved where the cache looks."""
    mp = pytest.MonkeyPatch()
    mp.setenv("FLOWKIT_CACHE", str(folders["cache"]))
    try:
        ev, report, path = train_and_save_evaluator(
            "bvh-folder", epochs=1, root=folders["a"], data_options={"label_pattern": PATTERN}
        )
    finally:
        mp.undo()
    assert report is not None and report["train_clips"] == 18 and report["test_clips"] == 4
    return ev, path


def test_the_folder_skeleton_round_trips_through_the_evaluator_file(folders, trained, cache):
    ev, path = trained
    loaded = MotionEvaluator.load(path)
    clips = load_dataset("bvh-folder", split="train", root=folders["a"], label_pattern=PATTERN)
    assert loaded.skeleton == clips.skeleton and loaded.skeleton.num_joints == 22
    # against the BVH reader itself: the first file's joints, parents and offsets (metres)
    src = read_bvh(folders["a"] / "dataset-1_bow_normal_001.bvh")
    assert loaded.skeleton.joint_names == tuple(src.joint_names)
    assert loaded.skeleton.parents == tuple(int(p) for p in src.parents)
    np.testing.assert_allclose(np.asarray(loaded.skeleton.rest_offsets), np.asarray(src.offsets), atol=1e-9)
    stored = torch.load(path, weights_only=True)
    assert stored["skeleton"] == loaded.skeleton.name and stored["skeleton_description"] == clips.skeleton.to_dict()
    assert loaded.label_names == clips.label_names and loaded.num_classes == 15
    # Bandai joint names (UpperLeg_R, ...): the facing joints are found, so clips are turned to face +Z
    assert loaded.preprocess == "facing-z,root-xyz"
    assert torch.equal(loaded.features(clips.windows(60)[0]), ev.features(clips.windows(60)[0]))


def test_files_holding_only_a_skeleton_name_still_load(tmp_path):
    shipped = MotionEvaluator.load(SHIPPED)
    assert shipped.skeleton == get_skeleton("bandai-namco-2")
    d = shipped.to_dict()
    assert d["skeleton_description"] == get_skeleton("bandai-namco-2").to_dict()
    d.pop("skeleton_description")  # what evaluator files written before descriptions were stored hold
    torch.save(d, tmp_path / "old.pt")
    assert MotionEvaluator.load(tmp_path / "old.pt").skeleton == shipped.skeleton
    d["skeleton"] = "bvh-22j-00000000"  # a folder's skeleton, but no description to rebuild it from
    torch.save(d, tmp_path / "nameless.pt")
    with pytest.raises(ValueError, match=r"nameless.pt: skeleton: unknown name 'bvh-22j-00000000'"):
        MotionEvaluator.load(tmp_path / "nameless.pt")


def test_cache_keys_differ_per_root_and_label_options(folders, cache, tmp_path):
    a = cached_path("bvh-folder", root=folders["a"], data_options={"label_pattern": PATTERN})
    b = cached_path("bvh-folder", root=folders["b"], data_options={"label_pattern": PATTERN})
    assert a != b and a.parent == b.parent == cache / "evaluators"
    (tmp_path / "link").symlink_to(folders["a"])  # the same folder by another path: the same evaluator
    assert cached_path("bvh-folder", root=tmp_path / "link", data_options={"label_pattern": PATTERN}) == a
    # options the loader fills in anyway, and on_error (which files are read is in the split), change nothing
    assert (
        cached_path(
            "bvh-folder", root=folders["a"], data_options={"label_pattern": PATTERN, "scale": 0.01, "on_error": "skip"}
        )
        == a
    )
    styled = cached_path(
        "bvh-folder", root=folders["a"], data_options={"label_pattern": r"dataset-1_(?P<label>[^_]+)_(?P<style>[^_]+)_"}
    )
    assert styled not in (a, b)
    assert cached_path("bvh-folder", "style", root=folders["a"], data_options={"label_pattern": PATTERN}) != a

    split1 = hashlib.sha256(BANDAI_1.split_file.read_bytes()).hexdigest()[:12]
    assert (
        cached_path("bandai-namco-1").name
        == f"bandai-namco-1-recipe{RECIPE_VERSION}-data{PREPROCESS_VERSION}-split{split1}.pt"
    )
    assert cached_path("bandai-namco-1", root=SAMPLE) != cached_path("bandai-namco-1", root=folders["a"])
    # the default location keeps the name the shipped and cached evaluators were written under
    split2 = hashlib.sha256(BANDAI_2.split_file.read_bytes()).hexdigest()[:12]
    expected = f"bandai-namco-2-recipe{RECIPE_VERSION}-data{PREPROCESS_VERSION}-split{split2}.pt"
    assert cached_path("bandai-namco-2").name == expected == "bandai-namco-2-recipe1-data3-split989ec25b6187.pt"
    assert cached_path("bandai-namco-2", root=default_root()).name == expected


def test_an_unlabelled_folder_cannot_train_an_evaluator(folders, cache, capsys):
    before = sorted((cache / "evaluators").glob("*"))
    assert main(["train-evaluator", "--data", "bvh-folder", "--data-root", str(folders["b"]), "--epochs", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"flowkit-motion train-evaluator: error: bvh-folder {folders['b']}: no labels, and an evaluator "
        "needs labels (a labels.csv or labels.json in the folder, per-file JSON, or --label-pattern REGEX)"
    )
    assert sorted((cache / "evaluators").glob("*")) == before  # nothing written


def test_an_evaluator_of_another_skeleton_is_refused_naming_both(folders, trained, cache):
    ev, _ = trained
    bandai = MotionEvaluator(
        ActionRecognizer(63, ev.num_classes),
        name="bandai-namco-1",
        skeleton="bandai-namco-2",
        fps=20.0,
        length=60,
        label_names=ev.label_names,
        preprocess="facing-z,root-xyz",
    )
    clips = load_dataset("bvh-folder", split="test", root=folders["a"], label_pattern=PATTERN)
    x, y = clips.windows(60)
    samples = MotionSamples(
        positions=np.repeat(x, 50, 0),
        labels=np.repeat(y, 50),
        label_names=clips.label_names,
        skeleton=clips.skeleton,
        fps=20.0,
    )
    with pytest.raises(
        ValueError,
        match=rf"skeleton '{clips.skeleton.name}' but the bandai-namco-1 evaluator needs "
        r"'bandai-namco-2' \(22 joints, the evaluator's 21\)",
    ):
        evaluate_samples(
            samples,
            data="bvh-folder",
            root=folders["a"],
            data_options={"label_pattern": PATTERN},
            evaluator=bandai,
            n=200,
            repeats=1,
        )
    # the folder's own evaluator, found in the cache by root + label options, accepts them
    res = evaluate_samples(
        samples, data="bvh-folder", root=folders["a"], data_options={"label_pattern": PATTERN}, n=200, repeats=1
    )
    assert res["evaluator"]["checksum"] == ev.checksum[:16] and res["evaluator"]["name"] == "bvh-folder"
    assert np.isfinite(res["rows"]["Real"]["fid"]["mean"]) and np.isfinite(res["rows"]["Generated"]["fid"]["mean"])
