"""Pretrained models end to end: a tiny-profile run on real Bandai-Namco-2 clips, evaluated,
packed by the real CLI into a temp folder, loaded, sampled and evaluated from there."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch

from flowkit_motion.cli import main as cli_main
from flowkit_motion.eval import ActionRecognizer, MotionEvaluator
from flowkit_motion.method.config import load_config
from flowkit_motion.method.packed import load_pretrained
from flowkit_motion.method.train import train_run
from flowkit_motion.pretrained import MAX_BYTES, pack_pretrained

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def setup(shared_data, tmp_path_factory):
    from flowkit_motion.data import load_dataset

    root = tmp_path_factory.mktemp("pretrained")
    train = load_dataset("bandai-namco-2", split="train")
    clips = train.subset(list(range(0, len(train), 12)))
    run = root / "run"
    train_run(
        load_config("dsdfm", profile="tiny", cond="action+style"),
        run,
        clips=clips,
        progress=False,
        device="cpu",
        log=lambda m: None,
    )
    torch.manual_seed(0)  # untrained evaluators: the packing does not depend on their quality
    action = MotionEvaluator(
        ActionRecognizer(63, 10),
        name="bandai-namco-2",
        skeleton="bandai-namco-2",
        fps=20.0,
        length=60,
        label_names=train.label_names,
        preprocess="facing-z,root-xyz",
    )
    style = MotionEvaluator(
        ActionRecognizer(63, 7),
        name="bandai-namco-2-style",
        skeleton="bandai-namco-2",
        fps=20.0,
        length=60,
        label_names=train.style_names,
        preprocess="facing-z,root-xyz",
    )
    paths = {"action": action.save(root / "action.pt"), "style": style.save(root / "style.pt")}
    metrics = root / "metrics"
    code = cli_main(
        [
            "evaluate",
            "--run",
            str(run),
            "--n",
            "210",
            "--repeats",
            "2",
            "--evaluator",
            str(paths["action"]),
            "--style-evaluator",
            str(paths["style"]),
            "--out",
            str(metrics),
        ]
    )
    assert code == 0
    return {
        "root": root,
        "run": run,
        "evaluators": paths,
        "metrics": metrics.with_name("metrics.json"),
        "style_names": list(train.style_names),
    }


@pytest.fixture(scope="module")
def run_cli(motion_cli):
    return lambda *args: subprocess.run([*motion_cli, *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def packed(setup, run_cli):
    out = setup["root"] / "models"
    res = run_cli(
        "pack-pretrained",
        "--run",
        str(setup["run"]),
        "--name",
        "tiny-styles",
        "--out",
        str(out),
        "--evaluator",
        str(setup["evaluators"]["action"]),
        "--style-evaluator",
        str(setup["evaluators"]["style"]),
        "--metrics",
        str(setup["metrics"]),
        "--guidance",
        "1.5",
    )
    assert res.returncode == 0, res.stderr
    assert "packed" in res.stdout and "MiB" in res.stdout
    return out / "tiny-styles"


def test_the_evaluated_run_has_reconstruction_and_style_rows(setup):
    result = json.loads(setup["metrics"].read_text())
    assert list(result["rows"]) == ["Real", "Reconstruction", "run"]
    assert "style_accuracy" in result["metrics"] and any("snap=false" in n for n in result["notes"])


def test_packed_folder_contents_checksums_and_size(packed, setup):
    manifest = json.loads((packed / "manifest.json").read_text())
    files = sorted(p.relative_to(packed).as_posix() for p in packed.rglob("*") if p.is_file())
    assert sorted(manifest["files"]) == [f for f in files if f != "manifest.json"]
    assert {
        "config.toml",
        "meta.json",
        "stage1/vqvae.pt",
        "stage2/model.pt",
        "evaluators/action.pt",
        "evaluators/style.pt",
        "LICENCE",
        "model_card.json",
    } <= set(manifest["files"])
    for rel, entry in manifest["files"].items():
        assert hashlib.sha256((packed / rel).read_bytes()).hexdigest() == entry["sha256"]
    # the run's own record names the digests of the packed (half-precision) weights, which load verifies
    recorded = json.loads((packed / "meta.json").read_text())["checksums"]
    assert recorded == {rel: manifest["files"][rel]["sha256"] for rel in ("stage1/vqvae.pt", "stage2/model.pt")}
    total = sum((packed / f).stat().st_size for f in files)
    assert total <= MAX_BYTES and manifest["total_bytes"] == total - (packed / "manifest.json").stat().st_size
    for rel in ("stage1/vqvae.pt", "stage2/model.pt"):
        state = torch.load(packed / rel, weights_only=True)["state_dict"]
        floats = [v.dtype for v in state.values() if v.is_floating_point()]
        assert floats and set(floats) == {torch.float16}
    assert torch.load(packed / "stage2/model.pt", weights_only=True)["stats"]["mean"].dtype == torch.float32
    licence = (packed / "LICENCE").read_text()
    assert "CC BY-NC 4.0" in licence and "Bandai Namco Research Inc." in licence
    card = json.loads((packed / "model_card.json").read_text())
    assert card["recommended_sampling"]["guidance"] == 1.5 and card["recommended_sampling"]["snap"] is False
    assert card["metrics"]["rows"]["Reconstruction"]["fid"]["mean"] > 0
    plaus = card["metrics"]["plausibility"]  # the model's own rows beside Real and Reconstruction, per action
    assert list(plaus["rows"])[:2] == ["Real", "Reconstruction"] and len(plaus["rows"]) == 3
    assert all(plaus["rows"][r]["jerk"]["mean"] > 0 for r in plaus["rows"]) and "walk" in plaus["actions"]["Real"]
    assert card["evaluators"]["style"]["classes"] == 7 and card["cond"] == "action+style"
    assert card["style_names"] == setup["style_names"]
    assert 0 < card["fp16_max_abs_difference_m"] < 0.05
    package_data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "pretrained/**" in package_data["flowkit_motion"]


def test_load_pretrained_samples_like_the_float32_run(packed, setup):
    from flowkit_motion.method.pipeline import load

    pipe = load_pretrained(packed, device="cpu")
    assert pipe.model_card["name"] == "tiny-styles" and pipe.num_classes == (10, 7)
    run = load(setup["run"], device="cpu")
    # the packer measures float16 at the run's own guidance (1); the loaded model's default is the card's 1.5
    assert pipe.config["stage2"]["guidance"] == 1.5
    a = run.sample(16, seed=0, sampler={"steps": 10})
    b = pipe.sample(16, seed=0, sampler={"steps": 10}, guidance=1.0)
    diff = float(np.abs(a.positions - b.positions).max())
    assert diff == pytest.approx(pipe.model_card["fp16_max_abs_difference_m"])  # the card's own measurement
    assert torch.equal(pipe.sample_latents(2, "walk", {"steps": 2}, style="elderly")[1], torch.tensor([[0, 1]] * 2))


def test_sample_and_evaluate_from_the_pretrained_folder(packed, setup, tmp_path, run_cli):
    from flowkit_motion.data import load_samples

    out = tmp_path / "p.npz"
    res = run_cli(
        "sample",
        "--pretrained",
        str(packed),
        "--n",
        "4",
        "--label",
        "run",
        "--style",
        "elderly",
        "--steps",
        "3",
        "--no-progress",
        "--out",
        str(out),
    )
    assert res.returncode == 0, res.stderr
    s = load_samples(out)
    assert s.labels.tolist() == [3] * 4 and s.styles.tolist() == [setup["style_names"].index("elderly")] * 4
    prefix = tmp_path / "m"
    assert (
        cli_main(["evaluate", "--pretrained", str(packed), "--n", "210", "--repeats", "2", "--out", str(prefix)]) == 0
    )
    result = json.loads(prefix.with_name("m.json").read_text())
    shipped = {k: MotionEvaluator.load(packed / "evaluators" / f"{k}.pt").checksum[:16] for k in ("action", "style")}
    assert result["evaluator"]["checksum"] == shipped["action"]
    assert result["style_evaluator"]["checksum"] == shipped["style"]
    assert "Reconstruction" in result["rows"]


def test_a_corrupted_file_or_unknown_name_is_a_one_line_error(packed, tmp_path, run_cli):
    broken = tmp_path / "broken"
    shutil.copytree(packed, broken)
    data = bytearray((broken / "stage2" / "model.pt").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (broken / "stage2" / "model.pt").write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"stage2/model.pt: sha256 .* does not match the manifest"):
        load_pretrained(broken)
    out = tmp_path / "x.npz"
    for args, pattern in (
        (["--pretrained", str(broken)], "stage2/model.pt: sha256"),
        (["--pretrained", "no-such-model"], "--pretrained: unknown model 'no-such-model'; valid: "),
    ):
        res = run_cli("sample", *args, "--n", "2", "--out", str(out))
        lines = res.stderr.strip().splitlines()
        assert res.returncode == 2 and len(lines) == 1 and pattern in lines[0], res.stderr
        assert not out.exists()


def test_packing_refuses_a_folder_over_the_limit_and_writes_nothing(setup):
    out = setup["root"] / "limited"
    with pytest.raises(ValueError, match=r"over the 0.10 MiB limit .*nothing was written"):
        pack_pretrained(
            setup["run"],
            "too-big",
            out,
            evaluator=setup["evaluators"]["action"],
            style_evaluator=setup["evaluators"]["style"],
            max_bytes=100 * 1024,
        )
    assert list(out.iterdir()) == []
    with pytest.raises(ValueError, match="name: 'a/b' must be"):
        pack_pretrained(setup["run"], "a/b", out)
    with pytest.raises(ValueError, match="metrics: .* was measured with evaluator"):
        pack_pretrained(
            setup["run"],
            "wrong-evaluator",
            out,
            evaluator=setup["evaluators"]["style"].with_name("style.pt"),
            style_evaluator=setup["evaluators"]["style"],
            metrics=setup["metrics"],
        )


def test_samples_with_reconstruct_from_match_evaluating_the_run(setup, tmp_path):
    """sample + evaluate --samples --reconstruct-from RUN gives the rows evaluate --run gave."""
    samples = tmp_path / "s.npz"
    assert (
        cli_main(
            ["sample", "--run", str(setup["run"]), "--n", "210", "--seed", "0", "--no-progress", "--out", str(samples)]
        )
        == 0
    )
    prefix = tmp_path / "e"
    assert (
        cli_main(
            [
                "evaluate",
                "--samples",
                str(samples),
                "--reconstruct-from",
                str(setup["run"]),
                "--n",
                "210",
                "--repeats",
                "2",
                "--evaluator",
                str(setup["evaluators"]["action"]),
                "--style-evaluator",
                str(setup["evaluators"]["style"]),
                "--name",
                "run",
                "--out",
                str(prefix),
            ]
        )
        == 0
    )
    again = json.loads(prefix.with_name("e.json").read_text())["rows"]
    assert again == json.loads(setup["metrics"].read_text())["rows"]
    assert cli_main(["evaluate", "--samples", str(samples), "--guidance", "2", "--out", str(prefix)]) == 2


def test_an_empty_cache_measures_with_the_shipped_evaluators(tmp_path, monkeypatch):
    from flowkit_motion.eval import load_evaluator
    from flowkit_motion.eval.shipped import pretrained_evaluators, shipped_evaluator
    from flowkit_motion.eval.train import data_version

    monkeypatch.setenv("FLOWKIT_CACHE", str(tmp_path / "cache"))
    lines: list[str] = []
    for target, shipped in zip(("action", "style"), pretrained_evaluators("bandai-namco-2")):
        ev = load_evaluator("bandai-namco-2", train_if_missing=False, target=target, log=lines.append)
        assert ev.checksum == shipped.checksum and ev.label_names == shipped.label_names
    assert len(lines) == 2 and all("using the one shipped with the pretrained model" in line for line in lines)
    assert not list(tmp_path.rglob("*.pt"))  # nothing trained, nothing copied
    # only for the data version they were trained from: a new split or recipe trains its own
    version = data_version("bandai-namco-2")
    assert shipped_evaluator("action", version) is not None
    assert shipped_evaluator("action", {**version, "recipe_version": version["recipe_version"] + 1}) is None
    assert shipped_evaluator("style", {**version, "split_sha256": "0" * 64}) is None
    with pytest.raises(FileNotFoundError, match="no trained bandai-namco-1 action evaluator"):
        load_evaluator("bandai-namco-1", train_if_missing=False, log=None)
