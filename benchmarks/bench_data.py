"""Data benchmarks: full Bandai-Namco-2 parse, cached load, BVH read/write, rendering.

Targets (idle 2-core machine): full parse + FK + resample of all 2,902 clips
<= 20 s with a process pool of 2; cached load <= 2 s; 4x4 grid GIF of 60-frame clips < 30 s;
a ``bvh-folder`` of 100 real BVH files (the dataset-2 archive's first 100) parses in < 10 s,
its cached reload < 1 s.

Usage:
    python benchmarks/bench_data.py [--root PATH] [--repeats 3] [--workers 2] [--unpack] [--only folder]
Prints a table of medians over the repeats, headed by date, commit, machine and load.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from common import median_time, print_header


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", default=None, help="Bandai-Namco-2 source (default: ../shared/data/bandai-namco-2)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--unpack", action="store_true", help="also time unpacking the archive into a fresh cache")
    ap.add_argument("--only", choices=["all", "folder"], default="all", help="'folder': only the bvh-folder case")
    args = ap.parse_args(argv)
    print_header()

    from flowkit_motion.data import load_dataset, read_bvh, write_bvh
    from flowkit_motion.data.bandai import default_root, parse_folder, resolve_source
    from flowkit_motion.render import render_gif

    root = Path(args.root) if args.root else default_root()
    rows = []
    if args.unpack:
        with tempfile.TemporaryDirectory() as d:
            old = os.environ.get("FLOWKIT_CACHE")
            os.environ["FLOWKIT_CACHE"] = d
            t = time.perf_counter()
            resolve_source(root)
            rows.append(("unpack archive into a fresh cache (once)", time.perf_counter() - t, "-"))
            if old is None:
                del os.environ["FLOWKIT_CACHE"]
            else:
                os.environ["FLOWKIT_CACHE"] = old
    folder, _ = resolve_source(root)
    files = sorted((folder / "data").glob("*.bvh"))
    n = len(files)
    rows += _bench_bvh_folder(files[:100], args.repeats, args.workers)
    if args.only == "folder":
        _print_rows(rows, args.repeats)
        return 0
    import resource

    def _cpu() -> float:
        a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

    c0 = _cpu()
    t_full = median_time(lambda: parse_folder(folder, workers=args.workers), args.repeats)
    cpu = (_cpu() - c0) / args.repeats
    rows.append((f"full parse+FK+resample, {n} clips, {args.workers} procs", t_full, "<= 20 s"))
    # on a shared machine wall time is inflated; CPU seconds / workers bounds the idle wall time
    rows.append((f"  same, CPU seconds (all processes) / {args.workers}", cpu / args.workers, "(idle estimate)"))
    load_dataset("bandai-namco-2", split="all", root=root)  # make sure the cache exists
    t_cached = median_time(lambda: load_dataset("bandai-namco-2", split="train", root=root), args.repeats * 2)
    rows.append(("cached load (split=train)", t_cached, "<= 2 s"))
    sample = files[:: max(1, n // 50)]
    t_read = median_time(lambda: [read_bvh(f) for f in sample], args.repeats) / len(sample)
    rows.append(("read_bvh per clip (1 proc)", t_read, "-"))
    ms = [read_bvh(f) for f in sample[:10]]
    with tempfile.TemporaryDirectory() as d:
        t_write = median_time(
            lambda: [write_bvh(Path(d) / "x.bvh", m.positions[:, 1:], "bandai-namco-2", m.fps) for m in ms],
            args.repeats,
        ) / len(ms)
        rows.append(("write_bvh per clip (rotations from positions)", t_write, "-"))
        clips = load_dataset("bandai-namco-2", split="test", root=root)
        x, y = clips.windows(60)
        idx = list(range(0, len(x), max(1, len(x) // 16)))[:16]
        titles = [clips.label_names[y[i]] for i in idx]
        t_render = median_time(
            lambda: render_gif(x[idx], clips.skeleton, Path(d) / "g.gif", titles=titles), args.repeats
        )
        rows.append(("render_gif 4x4 grid, 60 frames", t_render, "< 30 s"))
    _print_rows(rows, args.repeats)
    return 0


def _print_rows(rows, repeats: int) -> None:
    print(f"{'benchmark':52s} {'median s':>10s}  target")
    for name, t, target in rows:
        print(f"{name:52s} {t:10.3f}  {target}")
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"(cpu count {os.cpu_count()}, python {sys.version.split()[0]}, repeats {repeats}, load at the end {load})")


def _bench_bvh_folder(files, repeats: int, workers: int):
    """A plain folder of real BVH files (copies, outside the repository) as dataset bvh-folder."""
    import shutil

    from flowkit_motion.data import load_dataset

    rows = []
    old = os.environ.get("FLOWKIT_CACHE")
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "bvh"
        src.mkdir()
        for f in files:
            shutil.copy(f, src / f.name)
        pattern = r"dataset-2_(?P<label>[^_]+)_(?P<style>[^_]+)_"
        k = [0]

        def fresh() -> None:  # a new empty cache each time: a true first parse
            k[0] += 1
            os.environ["FLOWKIT_CACHE"] = str(Path(d) / f"cache{k[0]}")
            load_dataset("bvh-folder", root=src, label_pattern=pattern, workers=workers)

        try:
            t_parse = median_time(fresh, repeats)
            t_cached = median_time(
                lambda: load_dataset("bvh-folder", split="train", root=src, label_pattern=pattern), repeats * 2
            )
        finally:
            if old is None:
                os.environ.pop("FLOWKIT_CACHE", None)
            else:
                os.environ["FLOWKIT_CACHE"] = old
    rows.append((f"bvh-folder: {len(files)} real BVH files, parse, {workers} procs", t_parse, "< 10 s"))
    rows.append(("bvh-folder: cached reload (split=train)", t_cached, "< 1 s"))
    return rows


if __name__ == "__main__":
    sys.exit(main())
