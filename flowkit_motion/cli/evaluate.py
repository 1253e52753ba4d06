"""``flowkit-motion evaluate``: the paper's metrics for a sample file or a trained run."""
from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="FID, KID, precision, recall, diversity (+ accuracy, multimodality) with 95%% intervals",
        description="Evaluate generated motions against real ones (R repeats, mean ± 1.96·std/√R), with a "
                    "'Real' row (test clips against train clips) and, for a run, a 'Reconstruction' row (the same "
                    "test clips through the run's VQ-VAE). Writes JSON and Markdown and prints the table.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--samples", help="sample file (.npz from save_samples / flowkit-motion sample)")
    src.add_argument("--run", help="trained run folder: sample --n motions from it first")
    src.add_argument("--pretrained", metavar="NAME",
                     help="pretrained model (shipped name or packed folder): sample --n motions with its recommended "
                          "settings and evaluate them with the evaluators shipped with it")
    p.add_argument("--data", default=None, help="dataset / evaluator (default: from the samples' skeleton)")
    p.add_argument("--root", default=None, help="dataset location")
    p.add_argument("--n", type=int, default=1000, help="motions per set and repeat (default 1000)")
    p.add_argument("--repeats", type=int, default=20, help="repeats R (default 20)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--evaluator", default=None, help="evaluator file (default: the cached one, trained if missing)")
    p.add_argument("--style-evaluator", default=None,
                   help="style evaluator file for samples that carry styles (default: the cached one, trained if "
                        "missing: flowkit-motion train-evaluator --target style)")
    p.add_argument("--label", default=None,
                   help="with --run: action for all samples (default: every action equally often, or none "
                        "for unconditional runs)")
    p.add_argument("--style", default=None, help="with --run: style for all samples (runs trained with styles)")
    p.add_argument("--guidance", type=float, default=None, metavar="W",
                   help="with --run: classifier-free guidance scale (default: the run's stage2.guidance, 1 when unset)")
    p.add_argument("--snap", action=argparse.BooleanOptionalAction, default=None,
                   help="with --run: snap generated and reconstructed latents to the codebook (default: the run's)")
    p.add_argument("--reconstruct-from", default=None, metavar="RUN",
                   help="with --samples: add the Reconstruction row with this run's VQ-VAE (with --run: always added)")
    p.add_argument("--name", default=None, help="row name (default: Generated, or the run folder's name)")
    p.add_argument("--out", default=None,
                   help="output prefix: writes PREFIX.json and PREFIX.md (default: next to the samples, "
                        "or RUN/eval/metrics)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from flowkit_motion.data import load_samples
    from flowkit_motion.eval.evaluator import MotionEvaluator
    from flowkit_motion.eval.protocol import evaluate_samples, to_markdown, write_result

    import flowkit_motion
    from flowkit_motion.cli.sample import as_option_error, parse_label

    if args.guidance is not None:
        from flowkit.guidance import check_guidance_scale

        check_guidance_scale(args.guidance, "--guidance")
    pipe = None
    if args.samples:
        for opt in ("label", "style", "guidance", "snap"):
            if getattr(args, opt) is not None:
                raise ValueError(f"--{opt} applies to --run (sampling); the samples in {args.samples} are already drawn")
        samples = load_samples(args.samples)
        default_out = Path(args.samples).with_suffix("")
        default_out = default_out.with_name(default_out.name + ".eval")
        name = args.name or "Generated"
        if args.reconstruct_from:
            pipe = flowkit_motion.load(args.reconstruct_from)
    else:
        if args.reconstruct_from:
            raise ValueError("--reconstruct-from applies to --samples; with --run the run's own VQ-VAE is used")
        if args.pretrained:
            from flowkit_motion.pretrained import pretrained_evaluators, resolve_pretrained

            try:
                run_dir = resolve_pretrained(args.pretrained)
                pipe = flowkit_motion.load_pretrained(run_dir)
            except ValueError as exc:
                raise as_option_error(exc) from None
            rec = pipe.model_card.get("recommended_sampling", {})
            if args.guidance is None and pipe.conditional:
                args.guidance = rec.get("guidance")
            if args.snap is None:
                args.snap = rec.get("snap")
            shipped_action, shipped_style = pretrained_evaluators(run_dir)
            args.evaluator = args.evaluator or shipped_action
            args.style_evaluator = args.style_evaluator or shipped_style
        else:
            run_dir = Path(args.run)
            pipe = flowkit_motion.load(run_dir)
        print(f"[evaluate] sampling {args.n} motions from {run_dir} ({pipe.describe_sampler()})")
        try:
            samples = pipe.sample(args.n, label=parse_label(args.label), seed=args.seed, style=parse_label(args.style),
                                  guidance=args.guidance, snap=args.snap)
        except ValueError as exc:
            raise as_option_error(exc) from None
        default_out = (Path(f"{run_dir.name}.eval") / "metrics") if args.pretrained else run_dir / "eval" / "metrics"
        name = args.name or run_dir.name
    load_ev = lambda e: e if isinstance(e, MotionEvaluator) or e is None else MotionEvaluator.load(e)  # noqa: E731
    evaluator, style_evaluator = load_ev(args.evaluator), load_ev(args.style_evaluator)
    recon = {}
    if pipe is not None:
        recon = dict(reconstruct=lambda x: pipe.reconstruct(x, snap=args.snap),
                     reconstruct_note=pipe.describe_reconstruction(args.snap))
    result = evaluate_samples(samples, data=args.data, n=args.n, repeats=args.repeats, seed=args.seed,
                              evaluator=evaluator, root=args.root, name=name, log=print,
                              style_evaluator=style_evaluator, **recon)
    prefix = Path(args.out) if args.out else default_out
    paths = write_result(result, prefix.with_name(prefix.name + ".json"), prefix.with_name(prefix.name + ".md"))
    print(to_markdown(result))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0
