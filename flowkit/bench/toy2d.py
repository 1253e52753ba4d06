"""2-D toy benchmark: every coupler x every flow sampler on two toy transport problems.

Tasks (flowkit convention: source at t = 1, target data at t = 0):
``8gaussians-to-moons`` and ``normal-to-8gaussians`` (no ``>`` in a name: in a shell
command it is a redirect). For every registered coupler a drift
MLP is trained with a lean Adam loop on flowkit's ``derode`` objective with
``lambda_cl=0`` (plain flow matching / OT flow matching), plus a ``dsdfm`` row
(OT coupling + ``lambda_cl=0.3``, the paper's loss; coupler ``exact_ot`` by default, which
solves the same assignment as the paper's ``ctransform_ot`` exactly and much faster, so
the row isolates the consistency term) and, when torchcfm is
installed, torchcfm's ``ExactOptimalTransportConditionalFlowMatcher`` training the SAME
network with the same data stream, steps, batch, optimiser and seed.

Training batches come from :class:`ToyStream` (each step's draw seeded from the seed and
the step); ``--prefetch process`` draws and couples them in one worker process while the
main process trains on the previous batch, which takes the coupling off the step's
critical path when a core is free; ``inline`` couples inside the step; the default,
``auto``, takes ``process`` when a core is free at the start of the run and ``inline``
otherwise.

Reported per row: exact W2 to held-out target samples after sampling with every flow
sampler (1- and 10-step Euler, dopri5 at rtol 1e-5 with its NFE, the stochastic
samplers on the Gaussian-source task, plug-in samplers with their defaults), the
straightness of the learned flow, and training seconds (wall and process CPU). Written
to ``--out``: ``results.md``, ``results.json`` and ``trajectories_<method>.png``.

Run: ``flowkit toy2d`` (or ``python benchmarks/toy2d.py``); ``--quick`` for a smoke run.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import torch

from flowkit import couplers, drifts, objectives, samplers
from flowkit.bench.data2d import DISTRIBUTIONS
from flowkit.bench.flowmetrics import straightness, wasserstein2
from flowkit.bench.toy2d_report import plot_trajectories, write_report
from flowkit.checks import check_positive, check_positive_int
from flowkit.cpus import idle_cores
from flowkit.fit import fitting_samplers
from flowkit.progress import Progress
from flowkit.registry import unknown_name
from flowkit.train.data import NOISE, Position, close_stream, derive_seed, seeded_generator, stream_batches
from flowkit.types import Batch

TASKS: dict[str, tuple[str, str]] = {  # name -> (source at t = 1, target at t = 0)
    "8gaussians-to-moons": ("8gaussians", "moons"),
    "normal-to-8gaussians": ("normal", "8gaussians"),
}
# samplers whose update assumes the t = 1 end is N(0, I): only on Gaussian-source tasks
GAUSSIAN_SOURCE_SAMPLERS = frozenset({"divsde", "drift_sde"})
TORCHCFM_HINT = "pip install --no-deps torchcfm pot"
PREFETCH_MODES = ("auto", "inline", "thread", "process")


def coupler_options(cfg: "Config", name: str) -> dict[str, Any]:
    """Benchmark-only coupler options.

    ctransform_ot's default L-BFGS budget (500 iterations) costs many training steps per
    256-point pair in 2-D; ``--ctransform-max-iter`` (default 30) keeps the default run in
    budget, and the pairing gap to exact OT that this leaves is reported per row.
    """
    return {"max_iter": cfg.ctransform_max_iter} if name == "ctransform_ot" else {}


@dataclass
class Config:
    """Settings of one benchmark run (the CLI options)."""

    steps: int = 2000
    batch: int = 256
    lr: float = 1e-3
    hidden: int = 256
    depth: int = 3
    n_eval: int = 2000
    seed: int = 0
    seeds: int = 1  # repeats with seeds seed, seed + 1, ...: the spread is the noise level
    threads: int = 1
    tasks: list[str] = field(default_factory=lambda: list(TASKS))
    couplers: Optional[list[str]] = None  # None: every registered coupler
    dsdfm: bool = True
    dsdfm_coupler: str = "exact_ot"
    ctransform_max_iter: int = 30
    torchcfm: bool = True
    # where training batches are built: auto, inline, thread or process. auto takes process
    # when a core is free for its worker (0.68x TorchCFM's wall on an idle 2-core box) and
    # inline otherwise (there a worker made the exact-OT row slower: docs/performance.md)
    prefetch: str = "auto"
    straight_steps: int = 100
    gap_batches: int = 10
    plot_points: int = 300

    def check(self) -> "Config":
        for name in (
            "ctransform_max_iter",
            "seeds",
            "steps",
            "batch",
            "hidden",
            "depth",
            "n_eval",
            "threads",
            "straight_steps",
            "plot_points",
            "gap_batches",
        ):
            check_positive_int(getattr(self, name), name)
        check_positive(self.lr, "lr")
        if self.prefetch not in PREFETCH_MODES:
            raise ValueError(f"prefetch must be one of {', '.join(PREFETCH_MODES)}, got {self.prefetch!r}")
        self.tasks = [task_name(task) for task in self.tasks]
        return self


def resolve_prefetch(mode: str) -> tuple[str, str]:
    """``(mode, why)``: ``auto`` becomes ``process`` when a core is free for the worker beside
    the training process (at least 1.5 cores idle now, :func:`flowkit.cpus.idle_cores`),
    else ``inline``.

    Example:
        >>> resolve_prefetch("inline")
        ('inline', 'asked for')
    """
    if mode != "auto":
        return mode, "asked for"

    idle, why = idle_cores()
    return ("process" if idle >= 1.5 else "inline"), f"auto: {why}"


def task_name(name: str) -> str:
    """The task called ``name``, checked.

    Raises:
        flowkit.registry.UnknownNameError: unknown task (a ``ValueError``; the message
            lists the tasks and the closest).

    Example:
        >>> task_name("normal-to-8gaussians")
        'normal-to-8gaussians'
    """
    if name in TASKS:
        return name
    raise unknown_name("task", name, TASKS)


QUICK = dict(steps=60, batch=64, hidden=32, depth=2, n_eval=200, straight_steps=20, plot_points=50, gap_batches=2)


# -- data ---------------------------------------------------------------------------------
def draw(task: str, n: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """(target z0, source z1) batches of ``task``; target first, in both training loops."""
    source, target = TASKS[task]
    z0 = DISTRIBUTIONS[target](n, generator)
    z1 = DISTRIBUTIONS[source](n, generator)
    return z0, z1


def eval_sets(task: str, n: int, seed: int) -> dict[str, torch.Tensor]:
    """Held-out sets, independent of the training stream: source, two target sets."""
    source, target = TASKS[task]
    gen = torch.Generator().manual_seed(10_000 + seed)
    return {
        "source": DISTRIBUTIONS[source](n, gen),
        "target": DISTRIBUTIONS[target](n, gen),
        "target2": DISTRIBUTIONS[target](n, gen),
    }


# -- training -----------------------------------------------------------------------------
def make_model(cfg: Config, seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)  # identical initial weights for every row of a seed
    return drifts.build("mlp", dim=2, hidden=cfg.hidden, depth=cfg.depth)


class ToyStream:
    """The training batches of one run: step k's ``(z0, z1)``, paired by ``coupler`` if given.

    Step k draws from its own generator, seeded from ``(seed, k)``, so a batch does not
    depend on where it is built: inline, in a thread or in a worker process (the
    ``build(epoch, index)`` / ``steps_per_epoch`` interface of
    :func:`flowkit.train.data.stream_batches`), and the flowkit and torchcfm rows of a
    seed see the same data.

    Args:
        task: a name in :data:`TASKS`.
        batch: points per batch.
        seed: the run's seed.
        steps: batches per "epoch" (the run's length; later batches continue the stream).
        coupler: a built coupler, or ``None`` to return the draws unpaired.

    Example:
        >>> s = ToyStream("8gaussians-to-moons", batch=4, seed=0, steps=10)
        >>> z0, z1 = s.build(0, 3)
        >>> z0.shape, bool((s.build(0, 3)[1] == z1).all())
        (torch.Size([4, 2]), True)
    """

    def __init__(self, task: str, batch: int, seed: int, steps: int, coupler: Any = None) -> None:
        self.task, self.batch, self.seed, self.coupler = task, batch, seed, coupler
        self.steps_per_epoch = steps

    def build(self, epoch: int, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        gen = seeded_generator(derive_seed(self.seed, NOISE, epoch, index))
        z0, z1 = draw(self.task, self.batch, gen)
        if self.coupler is not None:
            z0, z1 = self.coupler.pair(z0, z1, generator=gen)
        return z0, z1


def train_flowkit(
    task: str, coupler: str, lambda_cl: float, cfg: Config, seed: int
) -> tuple[torch.nn.Module, dict[str, float]]:
    """Lean Adam loop: couple (in the ``cfg.prefetch`` builder), derode loss, step.

    Returns:
        ``(model, timing + final loss)``.
    """
    model = make_model(cfg, seed)
    pairing = couplers.build(coupler, **coupler_options(cfg, coupler))
    objective = objectives.build("derode", lambda_cl=lambda_cl)

    def loss_of(z0: torch.Tensor, z1: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, float]:
        out = objective(model, Batch(z0, z1), generator=gen)
        return out.loss, out.metrics["drift"] if "drift" in out.metrics else float(out.loss.detach())

    return model, _adam_loop(model, ToyStream(task, cfg.batch, seed, cfg.steps, pairing), cfg, seed, loss_of)


def _adam_loop(
    model: torch.nn.Module,
    stream: ToyStream,
    cfg: Config,
    seed: int,
    loss_of: Callable[[torch.Tensor, torch.Tensor, torch.Generator], tuple[torch.Tensor, float]],
) -> dict[str, float]:
    """``cfg.steps`` Adam steps on ``loss_of(z0, z1, gen)`` over ``stream``; timing + final loss.

    The batches are built ``cfg.prefetch``: with ``"process"`` one worker process draws and
    couples the next batches while this process trains, so the coupling leaves the
    critical path (a thread cannot do that for exact_ot: scipy's solver holds the GIL).
    """
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(seed + 1)  # the objective's draws (times t)
    losses: list[float] = []
    wall, cpu = time.perf_counter(), time.process_time()
    batches = stream_batches(stream, Position(), resolve_prefetch(cfg.prefetch)[0], workers=1, seed=seed)
    lines = Progress(f"toy2d {stream.task}", cfg.steps)  # only where stdout is no terminal
    try:
        for _, (z0, z1) in zip(range(cfg.steps), batches):
            loss, value = loss_of(z0, z1, gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(value)
            lines.update(loss=value)
    finally:
        lines.close()
        close_stream(batches)  # stops the worker now, not when the loader is collected
    timing = {"train_s": time.perf_counter() - wall, "train_cpu_s": time.process_time() - cpu}
    timing["final_loss"] = sum(losses[-50:]) / len(losses[-50:])
    return timing


def torchcfm_available() -> tuple[bool, str]:
    """(available, reason): torchcfm and POT importable?"""
    try:
        from torchcfm.conditional_flow_matching import ExactOptimalTransportConditionalFlowMatcher  # noqa: F401
    except ImportError as exc:
        return False, f"torchcfm not installed ({exc}); its row is skipped ({TORCHCFM_HINT})"
    return True, ""


def train_torchcfm(task: str, cfg: Config, seed: int) -> tuple[torch.nn.Module, dict[str, float]]:
    """torchcfm's exact-OT CFM (sigma = 0) on the same network, data stream, steps and seed.

    torchcfm's convention is t = 0 source, t = 1 target with target velocity
    ut = x1 - x0; ours is t = 1 source, so the network is called at 1 - t and regresses
    -ut: the same path and loss, only the time axis flipped, so both rows are sampled by
    the same flowkit samplers.
    """
    from torchcfm.conditional_flow_matching import ExactOptimalTransportConditionalFlowMatcher

    model = make_model(cfg, seed)
    np.random.seed(seed)  # torchcfm draws its plan samples from numpy's global RNG
    fm = ExactOptimalTransportConditionalFlowMatcher(sigma=0.0)

    def loss_of(z0: torch.Tensor, z1: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, float]:
        t, xt, ut = fm.sample_location_and_conditional_flow(z1, z0)
        loss = (model(xt, 1.0 - t) + ut).pow(2).mean()
        return loss, float(loss.detach())

    return model, _adam_loop(model, ToyStream(task, cfg.batch, seed, cfg.steps), cfg, seed, loss_of)


# -- evaluation ---------------------------------------------------------------------------
def pairing_gap(task: str, coupler: str, cfg: Config, seed: int) -> float:
    """Mean relative excess cost of ``coupler``'s pairing over exact OT on fresh batches."""
    pairing = couplers.build(coupler, **coupler_options(cfg, coupler))
    exact = couplers.build("exact_ot", precision="float64")
    gen = torch.Generator().manual_seed(30_000 + seed)
    gaps = []
    for _ in range(cfg.gap_batches):
        z0, z1 = draw(task, cfg.batch, gen)
        cost = float((z0 - pairing.pair(z0, z1, generator=gen)[1]).double().pow(2).sum())
        best = float((z0 - exact.pair(z0, z1)[1]).double().pow(2).sum())
        gaps.append((cost - best) / best)
    return sum(gaps) / len(gaps)


def sampler_configs(task: str) -> list[tuple[str, str, dict[str, Any]]]:
    """(column label, sampler name, options) for every flow sampler applicable to ``task``."""
    flow_samplers = set(fitting_samplers("derode"))  # the rows train a velocity
    gaussian_source = TASKS[task][0] == "normal"
    fixed = {
        "euler": [("euler-1", {"steps": 1}), ("euler-10", {"steps": 10})],
        "adaptive": [("dopri5", {"method": "dopri5", "rtol": 1e-5, "atol": 1e-5})],
    }
    out = []
    # the columns the benchmark is about first (euler, adaptive), then the others A-Z
    for name in sorted(samplers.names(), key=lambda n: ({"euler": 0, "adaptive": 1}.get(n, 2), n)):
        if name not in flow_samplers or (name in GAUSSIAN_SOURCE_SAMPLERS and not gaussian_source):
            continue
        for label, opts in fixed.get(name, [(name, {})]):
            out.append((label, name, opts))
    return out


def evaluate(model: torch.nn.Module, task: str, cfg: Config, seed: int) -> tuple[dict[str, Any], torch.Tensor]:
    """W2 / NFE per sampler and straightness; returns (metrics, Euler trajectory)."""
    model.eval()
    data = eval_sets(task, cfg.n_eval, seed)
    result: dict[str, Any] = {"samplers": {}}
    gen = torch.Generator().manual_seed(20_000 + seed)
    for label, name, opts in sampler_configs(task):
        sampler = samplers.build(name, **opts)
        start = time.perf_counter()
        x0 = sampler.sample(model, data["source"], generator=gen)
        result["samplers"][label] = {
            "sampler": name,
            "options": opts,
            "w2": wasserstein2(x0, data["target"]),
            "nfe": sampler.nfe,
            "sample_s": time.perf_counter() - start,
        }
    s, traj = straightness(model, data["source"], steps=cfg.straight_steps)
    result["straightness"] = s
    return result, traj


# -- the run ------------------------------------------------------------------------------
def methods(cfg: Config) -> list[dict[str, Any]]:
    """The rows to train: one per coupler (lambda_cl = 0), dsdfm, torchcfm."""
    names = cfg.couplers if cfg.couplers is not None else couplers.names()
    for name in names:
        couplers.get(name)  # unknown coupler: KeyError with the available names, before training
    rows = [{"method": f"fm-{n}", "coupler": n, "lambda_cl": 0.0, "impl": "flowkit"} for n in names]
    if cfg.dsdfm:
        rows.append({"method": "dsdfm", "coupler": cfg.dsdfm_coupler, "lambda_cl": 0.3, "impl": "flowkit"})
    if cfg.torchcfm:
        rows.append(
            {
                "method": "torchcfm-exact-ot",
                "coupler": "torchcfm OTPlanSampler('exact')",
                "lambda_cl": 0.0,
                "impl": "torchcfm",
            }
        )
    return rows


def _log(message: str) -> None:
    print(message, flush=True)  # progress lines must appear while a long run goes on


def run(cfg: Config, out_dir: Path, log: Callable[[str], None] = _log) -> list[dict[str, Any]]:
    """Train and evaluate every row on every task; write results.md/json and PNGs.

    Returns:
        The JSON rows (also written to ``out_dir / "results.json"``).
    """
    cfg.check()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if cfg.prefetch == "auto":  # once per run, so that every row of the table is built alike
        mode, why = resolve_prefetch(cfg.prefetch)
        cfg = replace(cfg, prefetch=mode)  # the caller's Config keeps "auto"
        log(f"prefetch: {mode} ({why})")
    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        return _run(cfg, out_dir, log)
    finally:
        torch.set_num_threads(threads)


def _run(cfg: Config, out_dir: Path, log: Callable[[str], None]) -> list[dict[str, Any]]:
    notes: list[str] = []
    if cfg.torchcfm:
        ok, reason = torchcfm_available()
        if not ok:
            cfg.torchcfm = False
            notes.append(reason)
            log(reason)
    rows: list[dict[str, Any]] = []
    floors: dict[str, float] = {}
    trajectories: dict[str, dict[str, torch.Tensor]] = {}
    specs = methods(cfg)
    for task, seed, spec in (
        (t, sd, sp) for t in cfg.tasks for sd in range(cfg.seed, cfg.seed + cfg.seeds) for sp in specs
    ):
        if task not in floors:
            data = eval_sets(task, cfg.n_eval, cfg.seed)
            floors[task] = wasserstein2(data["target2"], data["target"])
            trajectories.setdefault("_target", {})[task] = data["target"]
        if spec["impl"] == "torchcfm":
            model, timing = train_torchcfm(task, cfg, seed)
        else:
            model, timing = train_flowkit(task, spec["coupler"], spec["lambda_cl"], cfg, seed)
        metrics, traj = evaluate(model, task, cfg, seed)
        if spec["impl"] == "flowkit":
            metrics["pair_gap"] = pairing_gap(task, spec["coupler"], cfg, seed)
        row = {"task": task, **spec, **timing, **metrics, "seed": seed}
        rows.append(row)
        if seed == cfg.seed:
            trajectories.setdefault(spec["method"], {})[task] = traj[
                :: max(1, cfg.straight_steps // 20), : cfg.plot_points
            ]
        # results so far, after every row: a long run that is stopped still leaves its table
        write_report(asdict(cfg), floors, notes, rows, out_dir)
        s = metrics["samplers"]
        log(
            f"{task:20s} {spec['method']:20s} seed {seed}  W2 euler-1 {s['euler-1']['w2']:.3f}"
            f"  euler-10 {s['euler-10']['w2']:.3f}  "
            f"dopri5 {s['dopri5']['w2']:.3f} (NFE {s['dopri5']['nfe']})  S {metrics['straightness']:.3f}  "
            f"train {timing['train_s']:.1f}s"
        )
    write_report(asdict(cfg), floors, notes, rows, out_dir)
    plot_trajectories(trajectories, out_dir)
    return rows
