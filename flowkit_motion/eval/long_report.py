"""The long-take measures of one model in one call (docs/long-takes.md; the ablation can call it).

:func:`measure_long_takes` draws takes with :func:`flowkit_motion.method.long.generate`
and returns, as one flat dict:

- ``time_60s_take_s``: wall time of one 60-s take (after a warm-up take);
- ``drift_root_m`` / ``drift_floor_m``: root height and floor change over 60-s takes
  (first vs last 5 s);
- ``fid_long`` / ``fid_single`` / ``fid_ratio``, ``acc_long`` / ``acc_single``: FID against
  the real test windows and action accuracy of 3-s windows cut from 30-s takes, and of
  as many single-window samples with the same actions;
- ``segment_accuracy``: accuracy of the 3-s window in the middle of every segment of a
  six-action sequence;
- ``seam_*``: :func:`flowkit_motion.eval.takes.seam_ratios` at the sequence's transitions
  and at its window seams;
- ``continuation_*``: the velocity jump where a take continues a real clip (mean over
  joints of the second difference, m / frame^2), against real data's and the model's own
  95th percentile of the same quantity;
- ``inbetween_*`` / ``edit_*``: distance of the given frames / kept joints (m).

Example:
    >>> from flowkit_motion.method.packed import load_pretrained          # doctest: +SKIP
    >>> measure_long_takes(load_pretrained("bandai-namco-2"))["fid_ratio"]  # doctest: +SKIP
"""

from __future__ import annotations

import time
from typing import Any, Callable, Optional

import numpy as np

from flowkit.metrics.fid import fid
from flowkit_motion.data import load_dataset
from flowkit_motion.eval import takes
from flowkit_motion.eval.plausibility import foot_joints
from flowkit_motion.eval.pools import real_pool
from flowkit_motion.method.given import joint_indices
from flowkit_motion.method.long import generate

SEQUENCE = "walk:4,run:4,wave-both-hands:4,walk:4,raise-up-both-hands:4,walk-turn-left:4"


def _velocity_change(x: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.diff(np.asarray(x, dtype=np.float64), n=2, axis=-3), axis=-1).mean(-1)


def measure_long_takes(
    pipe: Any,
    evaluator: Any,
    root: Any = None,
    per_action: int = 4,
    clips: int = 8,
    seed: int = 0,
    sequence: str = SEQUENCE,
    log: Optional[Callable[[str, Any], None]] = None,
) -> dict[str, Any]:
    """Measure long takes of ``pipe`` (see the module docstring).

    Args:
        pipe: a motion pipeline of a dataset with an action evaluator (e.g. the pretrained).
        evaluator: its :class:`flowkit_motion.eval.MotionEvaluator` (action).
        root: the dataset's folder (default: the loader's).
        per_action: 30-s takes per action for FID and accuracy.
        clips: real test clips used as start / end / edit clips.
        seed: seed of every draw.
        log: called with (name, value) as each number is measured.
    """
    out: dict[str, Any] = {}

    def put(name: str, value: Any) -> None:
        out[name] = value
        if log is not None:
            log(name, value)

    W, fps = pipe.window, pipe.fps
    test = load_dataset(pipe.meta["dataset"], split="test", root=root)
    real_f, _, _ = real_pool(evaluator, test, "test")

    def accuracy(x: np.ndarray, y: np.ndarray) -> float:
        return float((evaluator.logits(x).argmax(1).numpy() == y).mean())

    generate(pipe, seconds=6, label=pipe.label_names[0], seed=seed)  # warm-up
    t0 = time.perf_counter()
    generate(pipe, seconds=60, label=pipe.label_names[0], seed=seed)
    put("time_60s_take_s", round(time.perf_counter() - t0, 2))
    long60 = generate(pipe, seconds=60, label=pipe.label_names[0], n=8, seed=seed + 1).samples.positions
    drift = takes.height_drift(long60, list(foot_joints(pipe.skeleton)), fps)
    put("drift_root_m", round(drift["root"], 4))
    put("drift_floor_m", round(drift["floor"], 4))

    cuts, labels = [], []
    for a, name in enumerate(pipe.label_names):
        x = generate(pipe, seconds=30, label=name, n=per_action, seed=seed + 10 + a).samples.positions
        c = takes.cut_windows(x, W)
        cuts.append(c)
        labels += [a] * len(c)
    cut, y = np.concatenate(cuts), np.asarray(labels)
    single = pipe.sample(len(cut), label=y.tolist(), seed=seed + 99).positions
    put("fid_long", round(fid(evaluator.features(cut), real_f), 3))
    put("fid_single", round(fid(evaluator.features(single), real_f), 3))
    put("fid_ratio", round(out["fid_long"] / out["fid_single"], 3))
    put("acc_long", round(accuracy(cut, y), 3))
    put("acc_single", round(accuracy(single, y), 3))
    put("fid_windows", len(cut))

    st = generate(pipe, sequence=sequence, n=8, seed=seed + 2)
    x = st.samples.positions
    bounds = np.concatenate([[0], st.transitions, [x.shape[1]]])
    mids = [(a + b) // 2 for a, b in zip(bounds[:-1], bounds[1:])]
    seg = np.concatenate([x[:, m - W // 2 : m + W // 2] for m in mids])
    seg_y = np.repeat([pipe.label_index(s.action) for s in st.segments], x.shape[0])
    put("segment_accuracy", round(accuracy(seg - seg[:, :1, :1], seg_y), 3))
    for name, frames in (("transitions", st.transitions), ("windows", [w + W // 2 for w in st.windows[1:]])):
        r = takes.seam_ratios(x, frames, pipe.skeleton, fps)
        put(f"seam_{name}_jerk", round(r["jerk"], 3))
        put(f"seam_{name}_skating", round(r["skating"], 3))

    real = [p[:W] for p in test.positions if len(p) >= W][: 2 * clips]
    jumps, ends = [], []
    for i, c in enumerate(real[:clips]):
        t = generate(pipe, seconds=5, start=c, seed=seed + i).samples.positions[0]
        change = _velocity_change(np.concatenate([c, t[1:]]))
        jumps.append(float(change[len(c) - 2 : len(c)].max()))
        ends.append(float(np.linalg.norm(t[0] - c[-1], axis=-1).max()))
    put("continuation_first_frame_err_m", max(ends))
    put("continuation_jump_max", round(max(jumps), 4))
    put("continuation_jump_mean", round(float(np.mean(jumps)), 4))
    put(
        "real_p95_velocity_change",
        round(float(np.percentile(np.concatenate([_velocity_change(p) for p in test.positions]), 95)), 4),
    )
    own = pipe.sample(200, seed=seed + 7).positions
    put("model_p95_velocity_change", round(float(np.percentile(_velocity_change(own), 95)), 4))

    errs = []
    for i in range(clips):
        a, b = real[i], real[clips + i]
        t = generate(pipe, seconds=4, start=a, end=b, seed=seed + i).samples.positions[0]
        errs.append(
            max(float(np.linalg.norm(t[0] - a[-1], axis=-1).max()), float(np.linalg.norm(t[-1] - b[0], axis=-1).max()))
        )
    put("inbetween_err_max_m", max(errs))

    keep = joint_indices(pipe.skeleton, "legs")
    kept, free = [], []
    for i, c in enumerate(real[:clips]):
        t = generate(pipe, edit=c, keep=keep, seed=seed + i, label=pipe.label_names[-1]).samples.positions[0]
        mask = np.zeros(c.shape[:2], dtype=bool)
        mask[:, keep] = True
        kept.append(takes.constraint_error(t, c, mask)["max"])
        free.append(takes.constraint_error(t, c, ~mask)["mean"])
    put("edit_kept_err_max_m", round(max(kept), 4))
    put("edit_free_change_mean_m", round(float(np.mean(free)), 4))
    return out


__all__ = ["SEQUENCE", "measure_long_takes"]
