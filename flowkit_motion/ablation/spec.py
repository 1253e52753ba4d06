"""What the ablation runs: profiles, stage-2 trainings and measurement rows.

A *training* is one stage-2 method trained by :func:`flowkit_motion.method.train.train_run`; every
training except the base one (``dsdfm``, which also trains the VQ-VAE) reuses the base
run's stage 1 (``stage1_from``), so all stage-2 methods share ONE latent space, with the
same drift network size, epochs and seed (from the method config's profile).

A *row* is one measurement: a training, a sampler (name + options), snap-to-codebook or
not, and what to measure (timing, the evaluation protocol, the DivSDE displacement).
Rows are grouped (``table3``, ``cond``, ``uncond``, ``coupler``, ``lambda``, ``eta``,
``steps``, ``latent``, ``time-to-quality``) and selected with ``--only`` by id, group or glob pattern.

Example:
    >>> from flowkit_motion.ablation.spec import build_plan, SCALES
    >>> trainings, rows = build_plan(SCALES["tiny"], samplers=["divsde", "euler"])
    >>> "t3-vpsde-s10" in {r.id for r in rows}
    True
"""

from __future__ import annotations

import fnmatch
import inspect
from dataclasses import asdict, dataclass, field
from typing import Any, Optional, Sequence

import flowkit.samplers
from flowkit.registry import Registry, unknown_name
from flowkit_motion.method.config import load_config


@dataclass(frozen=True)
class AblationScale:
    """Sizes of one ablation run.

    Attributes:
        name: "tiny" (test), "cpu-quick" (2 CPU cores, <= 60 min idle) or "paper" (GPU).
        config_profile: the method configs' ``[profile.<name>]`` used for every training.
        clips_per_label: train on this many clips per action (stratified subset), or None (all).
        n: generated motions per row (and real motions per set in the protocol).
        repeats: R of the evaluation protocol (mean and 1.96 std / sqrt(R)).
        batch: fixed sampling batch; timing = median over the n / batch batches after one
            warm-up batch.
        kid_subsets, diversity_pairs, multimodality_pairs: protocol sizes.
        table3_steps: sampler steps of the Table 3 analogue.
        steps: sampler steps of the steps ablation.
        etas: DivSDE eta values.
        seed: evaluation / sampling seed.
        ttq_n: motions per FID of the time-to-quality curves (one repeat, one generated set
            per snapshot).
        ttq_every_epochs: EMA snapshot interval (epochs) of the time-to-quality trainings.
    """

    name: str
    config_profile: str
    clips_per_label: Optional[int]
    n: int
    repeats: int
    batch: int
    kid_subsets: int
    diversity_pairs: int
    multimodality_pairs: int
    table3_steps: tuple[int, ...]
    steps: tuple[int, ...]
    etas: tuple[float, ...] = (0.0, 0.1, 0.5, 1.0)
    seed: int = 0
    description: str = ""
    ttq_n: int = 500
    ttq_every_epochs: int = 3

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


SCALES = Registry(None, "ablation scale", factories=False)
for _scale in (
    AblationScale(
        name="tiny",
        config_profile="tiny",
        clips_per_label=12,
        n=200,
        repeats=2,
        batch=100,
        kid_subsets=5,
        diversity_pairs=100,
        multimodality_pairs=10,
        table3_steps=(10, 20, 50),
        steps=(1, 2, 10),
        ttq_n=100,
        ttq_every_epochs=1,
        description="seconds-scale smoke test of the script (tiny models, 12 clips per action, n 200, R 2); "
        "its numbers mean nothing",
    ),
    AblationScale(
        name="cpu-quick",
        config_profile="cpu-quick",
        clips_per_label=None,
        n=1000,
        repeats=10,
        batch=250,
        kid_subsets=50,
        diversity_pairs=200,
        multimodality_pairs=20,
        table3_steps=(100, 500, 1000),
        steps=(1, 2, 10, 100),
        description="2 CPU cores: the cpu-quick method profile (VQ-VAE cpu-quick; transformer drift width 128, "
        "depth 2, 30 epochs), all training clips, n 1000 motions per row, R 10 repeats "
        "(paper: 20), KID 50 subsets, timing over 4 batches of 250 after one warm-up batch",
    ),
    AblationScale(
        name="paper",
        config_profile="paper",
        clips_per_label=None,
        n=2000,
        repeats=20,
        batch=500,
        kid_subsets=100,
        diversity_pairs=200,
        multimodality_pairs=20,
        table3_steps=(100, 500, 1000),
        steps=(1, 2, 10, 100),
        ttq_every_epochs=25,
        description="the paper's hyperparameters (500 epochs, paper VQ-VAE), for a GPU; n 2000, R 20",
    ),
):
    SCALES.register(_scale.name, _scale)


@dataclass(frozen=True)
class Training:
    """One stage-2 method on the shared latent space.

    Attributes:
        id: training id (folder name stem).
        config: method config name (``flowkit_motion/configs/<config>.toml``).
        overrides: ``key=value`` overrides on top of the profile.
        cond: "action" or "none".
        label: human-readable method name for tables.
        timed: save EMA snapshots every ``ttq_every_epochs`` epochs of the scale
            (:class:`flowkit.train.hooks.EMASnapshots`, off the training clock) for the
            time-to-quality curves.
    """

    id: str
    config: str
    overrides: tuple[str, ...] = ()
    cond: str = "action"
    label: str = ""
    timed: bool = False


BASE_TRAINING = "dsdfm"
# the methods of the time-to-quality group, in table order (VPSDE sets the FID thresholds)
TTQ_METHODS = ("dsdfm", "ot-nocl", "fm-random", "vpsde", "vesde")
TTQ_GROUP = "time-to-quality"


def _trainings() -> dict[str, Training]:
    base = [
        Training("dsdfm", "dsdfm", label="DSDFM (DerODE + DivSDE)"),
        Training("vpsde", "vpsde", label="VPSDE"),
        Training("vesde", "vesde", label="VESDE"),
        Training("fm-random", "fm-random", label="FM, random coupling"),
        Training("ot-nocl", "ot-nocl", label="OT, no consistency (lambda_cl 0)"),
        Training("dsdfm-random", "dsdfm", ("stage2.coupler.name=random",), label="DSDFM, random coupler"),
        Training(
            "dsdfm-ctransform", "dsdfm", ("stage2.coupler.name=ctransform_ot",), label="DSDFM, c-transform OT coupler"
        ),
        Training("dsdfm-lambda1", "dsdfm", ("stage2.objective.lambda_cl=1.0",), label="DSDFM, lambda_cl 1"),
        Training("dsdfm-zq", "dsdfm", ('stage2.latent="zq"',), label="DSDFM on zq"),
    ]
    out = {t.id: t for t in base}
    for name in ("dsdfm", "vpsde", "vesde", "fm-random", "ot-nocl"):
        t = out[name]
        out[f"{name}-uncond"] = Training(f"{name}-uncond", t.config, t.overrides, "none", t.label + ", unconditional")
    for name in TTQ_METHODS:
        t = out[name]
        out[f"{name}-timed"] = Training(f"{name}-timed", t.config, t.overrides, t.cond, t.label, timed=True)
    return out


TRAININGS = _trainings()

SCORE_TRAININGS = {"vp_sde": "vpsde", "ve_sde": "vesde"}  # score sampler -> the model it integrates


@dataclass(frozen=True)
class Row:
    """One measurement.

    Attributes:
        id: row id (unique; used by --only and as the state-file name).
        group: table it belongs to.
        training: :class:`Training` id.
        sampler: sampler override given to ``MotionPipeline.sample_latents`` (``{}``: the
            config's own sampler).
        label: method name in tables.
        snap: decode after snapping latents to the codebook (None: the config's choice).
        displacement: also measure std(sampler output - euler-1 output) on the same z1.
        params: extra keys for tables (steps, eta, coupler, lambda_cl, ...).
    """

    id: str
    group: str
    training: str
    sampler: dict[str, Any] = field(default_factory=dict)
    label: str = ""
    snap: Optional[bool] = None
    displacement: bool = False
    params: dict[str, Any] = field(default_factory=dict)


GROUPS = ("table3", "cond", "uncond", "coupler", "lambda", "eta", "steps", "latent", TTQ_GROUP)
DEFAULT_SAMPLERS = ("divsde", "euler")


def config_sampler(training: str) -> str:
    """The sampler a training's method config ships with (Table 3 samples each method with its own).

    Example:
        >>> config_sampler("vesde")
        've_sde'
    """
    return load_config(TRAININGS[training].config, deep=False)["stage2"]["sampler"]["name"]


def sampler_accepts(name: str, option: str) -> bool:
    """Whether the registered sampler ``name`` takes the keyword option ``option``."""
    return option in inspect.signature(flowkit.samplers.get(name).__init__).parameters


def check_samplers(names: Sequence[str]) -> list[str]:
    """Validate ``--samplers`` against the installed samplers (built-ins and plug-ins).

    Raises:
        ValueError: an unknown name (the message lists the installed samplers).
    """
    installed = flowkit.samplers.names()
    out = []
    for raw in names:
        name = raw.strip()
        if not name:
            continue
        if name not in installed:
            raise ValueError(f"--samplers: {unknown_name('sampler', name, installed)}")
        if name not in out:
            out.append(name)
    if not out:
        raise ValueError("--samplers: no sampler named")
    return out


def build_plan(
    profile: AblationScale, samplers: Sequence[str] = DEFAULT_SAMPLERS
) -> tuple[dict[str, Training], list[Row]]:
    """All trainings and rows of an ablation run.

    Args:
        profile: sizes.
        samplers: sampler names for the steps ablation (checked with :func:`check_samplers`).

    Returns:
        ``(trainings by id, rows in run order)``.
    """
    samplers = check_samplers(samplers)
    rows: list[Row] = []
    for method in ("dsdfm", "vpsde", "vesde"):
        for s in profile.table3_steps:
            rows.append(
                Row(
                    f"t3-{method}-s{s}",
                    "table3",
                    method,
                    {"name": config_sampler(method), "steps": s},
                    TRAININGS[method].label.split(" (")[0],
                    params={"steps": s, "method": method},
                )
            )
    derode1 = {"name": "euler", "steps": 1}
    for suffix, group in (("", "cond"), ("-uncond", "uncond")):
        for method in ("dsdfm", "vpsde", "vesde", "fm-random", "ot-nocl"):
            rows.append(
                Row(f"{group}-{method}", group, method + suffix, {}, TRAININGS[method].label, params={"method": method})
            )
        rows.append(
            Row(
                f"{group}-derode1",
                group,
                "dsdfm" + suffix,
                derode1,
                "DerODE alone (euler, 1 step)",
                params={"method": "derode1"},
            )
        )
    for coupler, tr in (("random", "dsdfm-random"), ("exact_ot", "dsdfm"), ("ctransform_ot", "dsdfm-ctransform")):
        rows.append(Row(f"coupler-{coupler}", "coupler", tr, {}, f"coupler {coupler}", params={"coupler": coupler}))
    for lam, tr in ((0.0, "ot-nocl"), (0.3, "dsdfm"), (1.0, "dsdfm-lambda1")):
        rows.append(Row(f"lambda-{lam:g}", "lambda", tr, {}, f"lambda_cl {lam:g}", params={"lambda_cl": lam}))
    for eta in profile.etas:
        rows.append(
            Row(
                f"eta-{eta:g}",
                "eta",
                "dsdfm",
                {"name": "divsde", "steps": 100, "eta": eta},
                f"DivSDE eta {eta:g}",
                displacement=True,
                params={"eta": eta, "steps": 100},
            )
        )
    for name in samplers:
        training = SCORE_TRAININGS.get(name, "dsdfm")
        if sampler_accepts(name, "steps"):
            for s in profile.steps:
                rows.append(
                    Row(
                        f"steps-{name}-s{s}",
                        "steps",
                        training,
                        {"name": name, "steps": s},
                        name,
                        displacement=name != "euler",
                        params={"sampler": name, "steps": s},
                    )
                )
        else:  # a plug-in without a steps option runs once at its defaults
            rows.append(
                Row(
                    f"steps-{name}",
                    "steps",
                    training,
                    {"name": name},
                    name,
                    displacement=True,
                    params={"sampler": name, "steps": None},
                )
            )
    # the flow-matching baseline samples with Euler at 100 steps (100 network evaluations vs
    # DivSDE's one): its own steps curve says what its FID costs in evaluations
    for s in profile.steps:
        rows.append(
            Row(
                f"steps-fm-random-euler-s{s}",
                "steps",
                "fm-random",
                {"name": "euler", "steps": s},
                "euler on FM, random coupling",
                params={"sampler": "euler (FM, random coupling)", "steps": s},
            )
        )
    for latent, tr in (("z", "dsdfm"), ("zq", "dsdfm-zq")):
        for snap in (False, True):
            rows.append(
                Row(
                    f"latent-{latent}{'-snap' if snap else ''}",
                    "latent",
                    tr,
                    {},
                    f"{latent}, snap {snap}",
                    snap=snap,
                    params={"latent": latent, "snap": snap},
                )
            )
    # FID against stage-2 training seconds: each method's own sampler, on EMA snapshots of its
    # own timed training (same latents, network, epochs and seed as its plain training)
    for method in TTQ_METHODS:
        rows.append(
            Row(f"ttq-{method}", TTQ_GROUP, f"{method}-timed", {}, TRAININGS[method].label, params={"method": method})
        )
    ids = [r.id for r in rows]
    assert len(ids) == len(set(ids)), "row ids must be unique"
    needed = {r.training for r in rows}
    return {k: v for k, v in TRAININGS.items() if k in needed}, rows


def select_rows(rows: Sequence[Row], only: Optional[str]) -> list[Row]:
    """Rows matching ``--only``: comma-separated ids, group names or glob patterns.

    Raises:
        ValueError: a pattern matching no row (the message lists the groups and a few ids).
    """
    if not only:
        return list(rows)
    chosen: list[Row] = []
    for pat in (p.strip() for p in only.split(",")):
        if not pat:
            continue
        hit = [r for r in rows if r.group == pat or r.id == pat or fnmatch.fnmatchcase(r.id, pat)]
        if not hit:
            sample = ", ".join(r.id for r in rows[:6])
            raise ValueError(
                f"--only: {pat!r} matches no row; groups: {', '.join(GROUPS)}; ids like {sample}, ... "
                "(--list prints them all)"
            )
        chosen.extend(r for r in hit if r not in chosen)
    order = {r.id: i for i, r in enumerate(rows)}
    return sorted(chosen, key=lambda r: order[r.id])


__all__ = [
    "AblationScale",
    "BASE_TRAINING",
    "GROUPS",
    "SCALES",
    "Row",
    "TRAININGS",
    "TTQ_GROUP",
    "TTQ_METHODS",
    "Training",
    "build_plan",
    "check_samplers",
    "sampler_accepts",
    "select_rows",
]
