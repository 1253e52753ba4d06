"""The quality recipe: its config, the run-level guidance default, and the demo's comparison table.

A tiny-profile run of ``dsdfm-quality`` (seconds) on a stratified subset of the real
Bandai-Namco-2 train split, trained with condition dropout.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from flowkit_motion.method.config import load_config, profiles_of
from flowkit_motion.method.pipeline import load
from flowkit_motion.method.schema import ConfigError
from flowkit_motion.method.train import train_run


@pytest.fixture(scope="module")
def clips(shared_data):
    from flowkit_motion.data import load_dataset

    train = load_dataset("bandai-namco-2", split="train")
    return train.subset(list(range(0, len(train), 40)))


@pytest.fixture(scope="module")
def guided_run(clips, tmp_path_factory):
    cfg = load_config("dsdfm-quality", profile="tiny", overrides=["stage2.guidance=2.5"])
    out = tmp_path_factory.mktemp("quality") / "run"
    train_run(cfg, out, clips=clips, progress=False, device="cpu", log=lambda m: None)
    return out


def test_quality_config_extends_dsdfm_and_changes_only_named_keys():
    assert {
        "quality",
        "quality-style",
        "quality-mlp",
        "quality-deep",
        "quality-deep4",
        "quality-ds2",
        "demo",
        "cpu-quick",
        "tiny",
        "paper",
    } <= set(profiles_of("dsdfm-quality"))
    dsdfm = load_config("dsdfm", profile="cpu-quick")
    for profile in (
        "quality",
        "quality-style",
        "quality-mlp",
        "quality-deep",
        "demo",
        "tiny",
        "cpu-quick",
        "paper",
        None,
    ):
        cfg = load_config("dsdfm-quality", profile=profile)
        assert cfg["method"]["name"] == "dsdfm-quality"
        # the paper's objective and coupler: what changes is conditioning, schedule and sampler
        # (quality-deep4, below, and the demo drop the consistency term)
        dropped = {"lambda_cl": 0.0} if profile == "demo" else {}
        assert cfg["stage2"]["objective"] == {**dsdfm["stage2"]["objective"], **dropped}
        assert cfg["stage2"]["coupler"] == dsdfm["stage2"]["coupler"]
        if profile not in ("demo", "tiny"):  # tiny keeps the parent's 10 smoke-test steps
            shifted = {"shift": 4.0} if profile == "quality-deep" else {}  # its measured best grid
            assert cfg["stage2"]["sampler"] == {"name": "euler", "steps": 5, **shifted}
            assert cfg["stage2"]["guidance"] == (2.5 if profile in ("quality-mlp", "quality-deep") else 3.0)
        assert cfg["stage2"]["cond_dropout"] > 0
    quality = load_config("dsdfm-quality", profile="quality")
    assert quality["data"]["cond"] == "action+style" and quality["stage1"] == dsdfm["stage1"]
    # quality-style: the VQ-VAE trained 3x longer (it keeps more style)
    # and stage 2 twice as long on its latents; nothing else differs
    style = load_config("dsdfm-quality", profile="quality-style")
    assert style["stage1"] == {**dsdfm["stage1"], "train": {"max_steps": 3000}}
    assert style["stage2"]["train"]["max_steps"] == 2 * quality["stage2"]["train"]["max_steps"]
    assert {**style["stage2"], "train": None} == {**quality["stage2"], "train": None}
    # quality-mlp (the second shipped model): quality-style's stage 2 on the per-frame MLP VQ-VAE,
    # trained 6,000 steps in the time the Transformer one takes for 3,000
    mlp = load_config("dsdfm-quality", profile="quality-mlp")
    assert mlp["stage1"] == {**dsdfm["stage1"], "model": {"spatial": "mlp"}, "train": {"max_steps": 6000}}
    assert {**mlp["stage2"], "guidance": None} == {**style["stage2"], "guidance": None}
    # quality-deep: quality-mlp with a third drift block
    deep = load_config("dsdfm-quality", profile="quality-deep")
    assert deep["stage1"] == mlp["stage1"] and deep["stage2"]["drift"] == {**mlp["stage2"]["drift"], "depth": 3}
    assert {**deep["stage2"], "drift": None, "sampler": None} == {**mlp["stage2"], "drift": None, "sampler": None}
    assert deep["stage2"]["sampler"] == {**mlp["stage2"]["sampler"], "shift": 4.0}
    # quality-deep4 (the shipped model): a fourth block, lambda_cl 0, unguided DPM-Solver++(2M)
    deep4 = load_config("dsdfm-quality", profile="quality-deep4")
    assert deep4["stage1"] == deep["stage1"] and deep4["stage2"]["drift"] == {**deep["stage2"]["drift"], "depth": 4}
    assert deep4["stage2"]["objective"] == {**dsdfm["stage2"]["objective"], "lambda_cl": 0.0}
    assert deep4["stage2"]["sampler"] == {"name": "dpmpp_2m", "steps": 10, "shift": 8.0}
    assert deep4["stage2"]["guidance"] == 1.0 and deep4["stage2"]["cond_dropout"] == deep["stage2"]["cond_dropout"]
    assert {**deep4["stage2"], "drift": None, "objective": None, "sampler": None, "guidance": None} == {
        **deep["stage2"],
        "drift": None,
        "objective": None,
        "sampler": None,
        "guidance": None,
    }
    # quality-ds2: quality-deep4 on the x2-downsampling VQ-VAE, the drift on pairs of latents
    ds2 = load_config("dsdfm-quality", profile="quality-ds2")
    assert ds2["stage1"] == {**deep4["stage1"], "model": {**deep4["stage1"]["model"], "downsample": 2}}
    assert ds2["stage2"]["drift"] == {**deep4["stage2"]["drift"], "patch": 2}
    assert {**ds2["stage2"], "drift": None} == {**deep4["stage2"], "drift": None}
    # quality-body: quality-deep4 on the body decoder, everything else equal
    body = load_config("dsdfm-quality", profile="quality-body")
    assert body["stage1"] == {**deep4["stage1"], "preset": "cpu-quick-body"}
    assert body["stage2"] == deep4["stage2"]
    assert quality["stage2"]["train"]["max_steps"] > 5 * 540  # cpu-quick: 30 epochs = 540 steps
    demo = load_config("dsdfm-quality", profile="demo")
    # the body decoder with the per-frame MLP encoder: rigid bones, and half the stage-1 time
    assert demo["stage1"]["preset"] == "cpu-quick-body" and demo["stage1"]["model"] == {"spatial": "mlp"}
    assert demo["stage2"]["sampler"] == {"name": "dpmpp_2m", "steps": 10, "shift": 4.0}
    assert demo["stage2"]["guidance"] == 3.0
    # the demo keeps cpu-quick's network; the minutes the MLP stage 1 saves pay for 80 epochs
    assert demo["stage2"]["drift"] == dsdfm["stage2"]["drift"]
    assert demo["stage2"]["train"]["epochs"] == 80 > dsdfm["stage2"]["train"]["epochs"] == 30
    # plain exact-OT flow matching, as the shipped model (J_CL measured no better there)
    assert demo["stage2"]["objective"]["lambda_cl"] == 0.0 < dsdfm["stage2"]["objective"]["lambda_cl"]


def test_guidance_config_key_is_checked():
    assert load_config("dsdfm", profile="tiny", overrides=["stage2.guidance=2"])["stage2"]["guidance"] == 2
    with pytest.raises(ConfigError, match=r"'stage2.guidance' must be a finite number >= 0, got -1.0"):
        load_config("dsdfm", profile="tiny", overrides=["stage2.guidance=-1.0"])
    with pytest.raises(ConfigError, match=r"'stage2.guidance' needs a conditional run"):
        load_config("dsdfm", profile="tiny", cond="none", overrides=["stage2.guidance=2.0"])
    with pytest.raises(ConfigError, match=r"stage2.guidance"):
        load_config("dsdfm", profile="tiny", overrides=['stage2.guidance="strong"'])


def test_sampling_defaults_to_the_runs_guidance(guided_run):
    pipe = load(guided_run, device="cpu")
    assert pipe.config["stage2"]["guidance"] == 2.5
    default = pipe.sample_latents(8, "walk", {"steps": 3}, style="active")[0]
    explicit = pipe.sample_latents(8, "walk", {"steps": 3}, style="active", guidance=2.5)[0]
    plain = pipe.sample_latents(8, "walk", {"steps": 3}, style="active", guidance=1.0)[0]
    assert torch.equal(default, explicit)
    assert not torch.equal(default, plain)
    # the guided drift is the independent formula v_null + w (v_cond - v_null)
    z, t = torch.randn(4, *pipe.latent_shape), torch.full((4,), 0.7)
    cond = pipe.labels_for(4, "walk", "active")
    with torch.no_grad():
        v_cond = pipe.model(z, t, cond)
        v_null = pipe.model(z, t, None)
        guided = pipe.guided_model(None)(z, t, cond)
    assert torch.allclose(guided, v_null + 2.5 * (v_cond - v_null), atol=1e-5)


def test_demo_table_sets_the_demo_beside_the_pretrained_card():
    from flowkit_motion.demo import PRETRAINED_NAME, pretrained_comparison
    from flowkit_motion.method.packed import MODEL_CARD, available_pretrained, resolve_pretrained

    assert pretrained_comparison({"rows": {}}, "dsdfm", name="no-such-model") == ""
    if PRETRAINED_NAME not in available_pretrained():
        pytest.skip(f"the pretrained model {PRETRAINED_NAME} is not shipped in this checkout")
    card = json.loads((resolve_pretrained(PRETRAINED_NAME) / MODEL_CARD).read_text())
    rows = card["metrics"]["rows"]
    gen = next(k for k in rows if k not in ("Real", "Reconstruction"))
    mine = {"rows": {"demo-run": {"fid": {"mean": 9.876}, "accuracy": {"mean": 0.123}}}}
    card_plaus = (card["metrics"].get("plausibility") or {}).get("rows") or {}
    n_plaus = 5 if card_plaus else 0  # the card's plausibility rows bring their columns
    table = pretrained_comparison(mine, "demo-run").splitlines()
    assert "9.876" in table[3] and "0.123" in table[3] and table[3].count(" - ") == 3 + n_plaus
    assert f"{rows[gen]['fid']['mean']:.3f}" in table[4]
    if card_plaus:
        assert "Jerk m/s³" in table[1] and f"{card_plaus[gen]['jerk']['mean']:.3f}" in table[4]
    assert f"{rows['Real']['accuracy']['mean']:.3f}" in table[5]
    assert f"{rows['Reconstruction']['fid']['mean']:.3f}" in table[6]
    assert pretrained_comparison(mine, "another-row") == ""
    # the demo's plausibility rows fill their columns
    mine["plausibility"] = {"rows": {"demo-run": {"jerk": {"mean": 71.5}, "skate_speed": {"mean": None}}}}
    table = pretrained_comparison(mine, "demo-run").splitlines()
    assert "Jerk m/s³" in table[1] and "Bone std mm" in table[1] and "71.500" in table[3]
    assert table[3].count(" - ") == 3 + 4  # style accuracy and the four plausibility columns it lacks


def test_load_pretrained_samples_with_the_cards_recommended_settings(guided_run, clips, tmp_path):
    from flowkit_motion.eval import ActionRecognizer, MotionEvaluator
    from flowkit_motion.method.packed import load_pretrained
    from flowkit_motion.pretrained import pack_pretrained

    torch.manual_seed(0)  # untrained evaluators: packing does not depend on their quality
    evs = {}
    for what, names in (("action", clips.label_names), ("style", clips.style_names)):
        ev = MotionEvaluator(
            ActionRecognizer(63, len(names)),
            name=f"bandai-namco-2-{what}",
            skeleton="bandai-namco-2",
            fps=20.0,
            length=60,
            label_names=names,
            preprocess="facing-z,root-xyz",
        )
        evs[what] = ev.save(tmp_path / f"{what}.pt")
    folder = pack_pretrained(
        guided_run,
        "guided",
        tmp_path / "models",
        evaluator=evs["action"],
        style_evaluator=evs["style"],
        guidance=3.0,
        snap=True,
    )
    pipe = load_pretrained(folder, device="cpu")
    assert pipe.model_card["recommended_sampling"]["guidance"] == 3.0
    assert pipe.config["stage2"]["guidance"] == 3.0 and pipe.config["stage2"]["snap_to_codebook"] is True
    default = pipe.sample(4, "walk", style="active", sampler={"steps": 2})
    card = pipe.sample(4, "walk", style="active", sampler={"steps": 2}, guidance=3.0, snap=True)
    plain = pipe.sample(4, "walk", style="active", sampler={"steps": 2}, guidance=1.0, snap=False)
    assert np.array_equal(default.positions, card.positions)
    assert not np.array_equal(default.positions, plain.positions)
    # without a recommendation the card carries the run's own stage2.guidance
    folder = pack_pretrained(
        guided_run, "run-default", tmp_path / "models", evaluator=evs["action"], style_evaluator=evs["style"]
    )
    assert load_pretrained(folder, device="cpu").model_card["recommended_sampling"]["guidance"] == 2.5


def _benchmark_rows(script: str, args: list[str], values: int) -> dict[str, tuple[float, ...]]:
    """Run benchmarks/studies/<script> and read its table: row name -> the last ``values`` numbers."""
    import subprocess
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "studies" / script
    proc = subprocess.run([sys.executable, str(path), *args], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = {}
    for line in proc.stdout.splitlines():
        parts = line.rsplit(None, values)
        try:
            rows[parts[0].strip()] = tuple(float(v) for v in parts[1:])
        except ValueError:  # the header lines
            pass
    return rows


@pytest.mark.slow
def test_style_neighbours_benchmark_finds_real_windows_among_their_style(shared_data):
    """benchmarks/studies/style_neighbours.py on the shipped model: a real test window's nearest
    training latent has its style (measured 0.967 with the defaults; a wrong search gives
    about 1/7), and the generated row is scored on the same footing."""
    rows = _benchmark_rows(
        "style_neighbours.py",
        ["--pretrained", "bandai-namco-2", "--n", "200", "--train-per-clip", "1", "--test-per-clip", "1"],
        4,
    )
    assert set(rows) == {"real test windows", "generated"}, rows
    agree, dist, acc, nn_acc = rows["real test windows"]
    assert agree > 0.9 and dist > 0 and acc > 0.7 and nn_acc > 0.7
    assert all(0.0 <= v <= 1.0 for i, v in enumerate(rows["generated"]) if i != 1) and rows["generated"][1] > 0


@pytest.mark.slow
def test_style_latent_classifier_benchmark_guides_towards_the_asked_style(shared_data):
    """benchmarks/studies/style_latent_classifier.py on the shipped model: the latent classifier
    separates real test latents' styles (measured 0.95 with these small settings; chance is
    1/7), and classifier guidance moves generated latents towards the asked style by that
    classifier (0.83 -> 0.93 measured; a wrong sign of the guidance term lowers it)."""
    rows = _benchmark_rows(
        "style_latent_classifier.py",
        [
            "--pretrained",
            "bandai-namco-2",
            "--n",
            "200",
            "--classifier-steps",
            "300",
            "--scales",
            "0,2",
            "--train-per-clip",
            "1",
            "--test-per-clip",
            "1",
        ],
        3,
    )
    real = rows["real test windows"]
    unguided, guided = rows["generated, classifier guidance 0"], rows["generated, classifier guidance 2"]
    assert real[0] > 0.8 and real[1] > 0.7, real
    assert guided[0] > unguided[0] + 0.03, (unguided, guided)
    assert all(0.0 <= v <= 1.0 for v in (*unguided, *guided))


@pytest.mark.slow
def test_style_ceiling_benchmark_separates_real_from_the_round_trip(shared_data):
    """benchmarks/studies/style_ceiling.py on the shipped model: real windows keep their style, the
    VQ-VAE round trip is scored on the same windows and every diagnostic row is printed."""
    rows = _benchmark_rows("style_ceiling.py", ["--pretrained", "bandai-namco-2", "--per-clip", "1"], 3)
    assert len(rows) == 8, rows
    assert rows["Real"][0] == 0.0 and rows["Real"][2] > 0.9  # (MPJPE, action acc., style acc.)
    assert rows["VQ-VAE round trip"][0] > 5.0
    assert rows["real, 5-frame moving average"][0] < rows["VQ-VAE round trip"][0]


def test_the_shipped_model_is_what_its_profile_resolves_to():
    # docs/quality.md's retraining recipe: the packed config is the profile's, sampling
    # defaults included, and the model card recommends what the config samples with
    import json
    import tomllib

    from flowkit_motion.method.packed import MODEL_CARD, resolve_pretrained

    folder = resolve_pretrained("bandai-namco-2")
    card = json.loads((folder / MODEL_CARD).read_text())
    packed = tomllib.loads((folder / "config.toml").read_text())
    profile = card["method"]["profile"]
    assert profile == "quality-body" and packed == load_config("dsdfm-quality", profile=profile)
    rec = card["recommended_sampling"]
    assert rec == {
        "sampler": packed["stage2"]["sampler"],
        "guidance": packed["stage2"]["guidance"],
        "snap": packed["stage2"]["snap_to_codebook"],
    }
    assert card["licence"].startswith("CC BY-NC 4.0")
