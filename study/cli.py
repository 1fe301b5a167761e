"""Command line: ``python -m study train | variants | study | ablation | report | stages | play``."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from study import design
from study.config import ConfigError, load_config, parse_override, read_variant_file
from study.executors import EXECUTORS


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seed must be an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"seed must be a non-negative integer, got {value}")
    return value


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m study", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train one (variant, seed) run and write its run folder")
    _run_args(t)
    t.add_argument("--episodes", type=_positive, default=None, help="training episodes (default: the protocol's)")
    t.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override any config key, e.g. --set eval_episodes=10 (repeatable)",
    )
    t.add_argument("--out", type=Path, default=None, help="write the run folder here instead")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument(
        "--no-resume", action="store_true", help="ignore a checkpoint of an interrupted run and start from episode 0"
    )

    sub.add_parser("variants", help="list the variants with their one-line descriptions")

    s = sub.add_parser("study", help="train every missing or stale run of a design, then build the report")
    _pipeline_args(s)
    a = sub.add_parser("ablation", help="one variant's ablation notebook next to core (trains missing runs)")
    a.add_argument("variant", help="a file name in ablations/ (not core)")
    _pipeline_args(a)

    r = sub.add_parser("report", help="build the report from existing runs (no training), with an HTML rendering")
    r.add_argument("--design", choices=design.design_names(), default="full", help="study design (default: full)")
    r.add_argument("--allow-partial", action="store_true", help="build a PARTIAL report when runs are missing")
    r.add_argument("--reps", type=_positive, default=None, help="bootstrap resamples (default: the design's)")
    r.add_argument("--results", type=Path, default=None, help="another results root (default: the design's)")

    st = sub.add_parser("stages", help="the stages the report reads (fresh goals, rollouts, reachability); no training")
    st.add_argument("--design", choices=design.design_names(), default="full", help="study design (default: full)")
    st.add_argument("--results", type=Path, default=None, help="another results root (default: the design's)")
    st.add_argument("--only", action="append", default=None, metavar="STAGE", help="one stage (repeatable)")
    st.add_argument("--jobs", type=_positive, default=None, help="runs evaluated at a time (default: the cores)")

    pl = sub.add_parser("play", help="evaluate a run's shipped policy on its test goals; --render writes a GIF")
    _run_args(pl)
    pl.add_argument(
        "--episodes", type=_positive, default=None, help="test episodes (default: the run's, as in its evaluations)"
    )
    pl.add_argument("--render", type=Path, default=None, metavar="OUT.gif", help="write a GIF of the first episodes")
    pl.add_argument("--render-episodes", type=_positive, default=4, help="episodes in the GIF (default: 4)")
    pl.add_argument("--run", type=Path, default=None, help="a run folder (instead of --variant/--seed/--results)")
    return p


def _run_args(p: argparse.ArgumentParser) -> None:
    """The options that name one run: ``--variant``, ``--seed``, ``--results`` (shared by train and play)."""
    p.add_argument("--variant", default=design.BASE_VARIANT, help="a file name in ablations/ (default: core)")
    p.add_argument("--seed", type=_seed, default=42, help="run seed (default: 42)")
    p.add_argument(
        "--results",
        type=Path,
        default=None,
        help=f"results root (default: {design.FULL.results_root.relative_to(design.REPO_ROOT)}/)",
    )


def _pipeline_args(p: argparse.ArgumentParser) -> None:
    """The options shared by ``study`` and ``ablation``."""
    p.add_argument("--design", choices=design.design_names(), default="full", help="study design (default: full)")
    p.add_argument("--jobs", type=_positive, default=None, help="parallel jobs (default: the number of cores)")
    p.add_argument(
        "--group",
        type=_positive,
        default=None,
        help="runs trained together per job, updates in lockstep, same files as alone "
        "(default: 15 with the local executor, 1 with ray)",
    )
    p.add_argument(
        "--executor", choices=sorted(EXECUTORS), default="local", help="where runs execute (default: local processes)"
    )
    p.add_argument("--results", type=Path, default=None, help="another results root (default: the design's)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def cmd_train(args: argparse.Namespace) -> int:
    overrides = dict(parse_override(o) for o in args.overrides)
    if args.episodes is not None:
        overrides["episodes"] = args.episodes
    cfg = load_config(args.variant, args.seed, overrides)
    from study.train import train_run  # after the config checks: a typo is reported without importing torch

    out = args.out or design.run_dir(args.results or design.FULL.results_root, cfg.variant, cfg.seed)
    result = train_run(cfg, out, progress=not args.no_progress, resume=not args.no_resume)
    last = result.evals[-1]
    print(
        f"{cfg.variant} seed {cfg.seed}: final success {last['success_rate']:.2f} after {last['episode']} "
        f"episodes, {result.wall_s:.0f} s -> {out}"
    )
    return 0


def cmd_variants(_: argparse.Namespace) -> int:
    names = design.available_variants()
    width = max(map(len, names))
    for name in names:
        values = read_variant_file(design.variant_file(name))
        desc = values.pop("description", "(no description)")
        print(f"{name:<{width}}  {desc}")
        if name != design.BASE_VARIANT:
            changes = ", ".join(f"{k} = {_toml_value(v)}" for k, v in values.items())
            print(f"{'':<{width}}  changes: {changes}")
    return 0


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple):
        return str(list(value))
    return f"{value:_}" if isinstance(value, int) else str(value)


INTERRUPTED = (
    "interrupted: finished runs are kept; run the same command again to train what is left "
    "(interrupted runs resume from their last checkpoint)"
)


def cmd_study(args: argparse.Namespace) -> int:
    from study import schedule

    d = schedule.resolve_design(args.design, args.results)
    try:
        result = schedule.run_study(d, args.jobs, args.executor, progress=not args.no_progress, group=args.group)
    except KeyboardInterrupt:
        print(INTERRUPTED, file=sys.stderr)
        return 130
    print(result.summary())
    return result.exit_code


def cmd_ablation(args: argparse.Namespace) -> int:
    from study import schedule

    d = schedule.resolve_design(args.design, args.results)
    try:
        result = schedule.run_ablation(
            d, args.variant, args.jobs, args.executor, progress=not args.no_progress, group=args.group
        )
    except KeyboardInterrupt:
        print(INTERRUPTED, file=sys.stderr)
        return 130
    print(result.summary())
    if result.exit_code == 0:
        print(f"ablation notebook: {result.notebooks[-1].job.output}")
    return result.exit_code


def cmd_report(args: argparse.Namespace) -> int:
    from study import schedule
    from study.analysis.report import render_notebook
    from study.analysis.tables import StudyIncomplete

    d = schedule.resolve_design(args.design, args.results)
    try:
        notebook, html = render_notebook(d, allow_partial=args.allow_partial, reps=args.reps)
    except StudyIncomplete as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"report: {d.report_dir / 'REPORT.md'} (notebook {notebook}, HTML {html})")
    return 0


def cmd_stages(args: argparse.Namespace) -> int:
    from study import schedule, stages

    d = schedule.resolve_design(args.design, args.results)
    stages.run_stages(d, only=tuple(args.only or stages.STAGES), jobs=args.jobs or os.cpu_count() or 1)
    return 0


def cmd_play(args: argparse.Namespace) -> int:
    if args.render is not None and args.render.suffix.lower() != ".gif":
        raise ConfigError(f"--render writes a GIF: give a path ending in .gif, got {str(args.render)!r}")
    if args.run is None and not design.variant_file(args.variant).exists():
        known = ", ".join(design.available_variants())
        raise ConfigError(f"unknown variant {args.variant!r}; known variants: {known}")
    folder = args.run or design.run_dir(args.results or design.FULL.results_root, args.variant, args.seed)
    from study.play import play, write_gif

    res = play(folder, args.episodes, render_episodes=args.render_episodes if args.render else 0)
    n = len(res.seeds)
    print(
        f"{res.cfg.variant} seed {res.cfg.seed}: success {res.success_rate:.2f} on {n} test episodes "
        f"(mean final distance {res.final_distances.mean():.3f} m)"
    )
    last = res.last_eval
    if last is not None and n == res.cfg.eval_episodes:
        same = "reproduced exactly" if last["success_rate"] == res.success_rate else "NOT reproduced"
        print(f"the run's last evaluation (episode {int(last['episode'])}): {last['success_rate']:.2f} ({same})")
    if args.render:
        write_gif(res, args.render)
        print(f"rollouts of the first {res.frames.shape[0]} episodes -> {args.render}")
    return 0


COMMANDS = {
    "train": cmd_train,
    "variants": cmd_variants,
    "study": cmd_study,
    "ablation": cmd_ablation,
    "report": cmd_report,
    "stages": cmd_stages,
    "play": cmd_play,
}


def main(argv: list[str] | None = None) -> int:
    try:
        parser = build_parser()
    except design.DesignError as e:  # the --results help names the full design's folder: it reads the design files
        print(f"error: {e}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except (ConfigError, design.DesignError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except Exception as e:
        # imported here so that the CLI starts without torch; both are raised only after training began
        from study.guard import NonFiniteError
        from study.runs import RunBusyError, RunWriteError

        if isinstance(e, RunWriteError | NonFiniteError | RunBusyError):
            print(f"error: {e}", file=sys.stderr)
            return 1
        raise
