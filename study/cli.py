"""Command line: ``python -m study train | variants | study | ablation | report | stages | play``."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import typing
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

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


def _design(text: str) -> str:
    names = design.design_names()
    if text not in names:
        raise argparse.ArgumentTypeError(
            f"unknown study design {text!r}{design.did_you_mean(text, names)}; choose one of {', '.join(names)}"
        )
    return text


class _Parser(argparse.ArgumentParser):
    """argparse with the error on the first line of stderr (then the usage), as every other error of the CLI."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"error: {message}\n{self.format_usage()}run `{self.prog} --help` for the options\n")


def _sub(sub: Any, name: str, summary: str, epilog: str) -> argparse.ArgumentParser:
    """A subcommand with a one-line description (``summary``) and examples (``epilog``) in its ``--help``."""
    return sub.add_parser(
        name,
        help=summary,
        description=summary[0].upper() + summary[1:] + ".",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


TRAIN_EPILOG = """\
where the run goes:
  a run of the full design (a variant and seed that designs/full.toml lists, no --episodes, no --set) goes to
  results/runs/<variant>/seed-<seed>/: when that folder holds the run already, complete, it says "up to date"
  and trains nothing. Any other run goes to results-scratch/runs/<variant>/seed-<seed>/, which git ignores.
  --out DIR or --results DIR choose the folder. A complete run of another config or training-code version is
  never replaced: the command stops (exit 2) unless --force.

examples:
  python -m study train --variant per --seed 3 --episodes 40 --set eval_episodes=20   # results-scratch/
  python -m study train --variant core --seed 42 --out /tmp/core-42                    # a full run, elsewhere
"""


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m study", description=__doc__.replace("``", ""))
    sub = p.add_subparsers(dest="command", required=True)

    t = _sub(sub, "train", "train one (variant, seed) run and write its run folder", TRAIN_EPILOG)
    scratch = design.rel_path(design.SCRATCH_ROOT)
    _run_args(t, f"{design.rel_path(design.FULL.results_root)}/ for a run of the full design, else {scratch}/")
    t.add_argument("--episodes", type=_positive, default=None, help="training episodes (default: the protocol's)")
    t.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override any config key, e.g. --set eval_episodes=10 (repeatable)",
    )
    t.add_argument(
        "--out", type=Path, default=None, help="write the run folder here (default: see 'where the run goes')"
    )
    t.add_argument(
        "--force", action="store_true", help="replace a complete run in the folder, whatever its config (retrains)"
    )
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument(
        "--no-resume", action="store_true", help="ignore a checkpoint of an interrupted run and start from episode 0"
    )

    _sub(
        sub,
        "variants",
        "list the variants with their one-line descriptions and what each changes",
        "example:\n  python -m study variants",
    )

    s = _sub(
        sub,
        "study",
        "train every missing or stale run of a design, then build the report",
        "examples:\n  python -m study study --dry-run              # what it would train, what is up to date\n"
        "  python -m study study --design smoke --jobs 2   # the tiny design under results-smoke/",
    )
    _pipeline_args(s)
    a = _sub(
        sub,
        "ablation",
        "one variant's ablation notebook next to core (trains its missing or stale runs first)",
        "examples:\n  python -m study ablation per             # results/ablations/per.ipynb\n"
        "  python -m study ablation per --dry-run   # what it would train",
    )
    a.add_argument("variant", nargs="?", default=None, help="a variant of the design (not core)")
    _pipeline_args(a)

    r = _sub(
        sub,
        "report",
        "build the report from the existing runs (no training), with its HTML rendering",
        "examples:\n  python -m study report                          # report/REPORT.md and REPORT.html\n"
        "  python -m study report --design smoke --allow-partial",
    )
    r.add_argument("--design", type=_design, default="full", help=_DESIGN_HELP)
    r.add_argument("--allow-partial", action="store_true", help="build a PARTIAL report when runs are missing")
    r.add_argument("--reps", type=_positive, default=None, help="bootstrap resamples (default: the design's)")
    r.add_argument("--results", type=Path, default=None, help="another results root (default: the design's)")
    r.add_argument("--force", action="store_true", help=_FORCE_HELP)

    st = _sub(
        sub,
        "stages",
        "compute what the report reads besides the runs (fresh goals, rollouts, reachability); no training",
        "examples:\n  python -m study stages\n  python -m study stages --only fresh_goals --jobs 2",
    )
    st.add_argument("--design", type=_design, default="full", help=_DESIGN_HELP)
    st.add_argument("--results", type=Path, default=None, help="another results root (default: the design's)")
    st.add_argument("--only", action="append", default=None, metavar="STAGE", help="one stage (repeatable)")
    st.add_argument("--jobs", type=_positive, default=None, help="runs evaluated at a time (default: the cores)")

    pl = _sub(
        sub,
        "play",
        "evaluate a run's shipped policy on its test goals (--render also writes a GIF)",
        "examples:\n  python -m study play --variant core --seed 42\n"
        "  python -m study play --variant no_her --seed 42 --render no_her.gif",
    )
    _run_args(pl)
    pl.add_argument(
        "--episodes", type=_positive, default=None, help="test episodes (default: the run's, as in its evaluations)"
    )
    pl.add_argument("--render", type=Path, default=None, metavar="OUT.gif", help="write a GIF of the first episodes")
    pl.add_argument("--render-episodes", type=_positive, default=4, help="episodes in the GIF (default: 4)")
    pl.add_argument("--run", type=Path, default=None, help="a run folder (instead of --variant/--seed/--results)")
    return p


def _run_args(p: argparse.ArgumentParser, results_default: str | None = None) -> None:
    """The options that name one run: ``--variant``, ``--seed``, ``--results`` (shared by train and play)."""
    p.add_argument("--variant", default=design.BASE_VARIANT, help="a file name in ablations/ (default: core)")
    p.add_argument("--seed", type=_seed, default=42, help="run seed (default: 42)")
    default = results_default or f"{design.rel_path(design.FULL.results_root)}/"
    p.add_argument("--results", type=Path, default=None, help=f"results root (default: {default})")


_DESIGN_HELP = "study design: a file name in designs/ (default: full)"
_FORCE_HELP = (
    "rebuild the ablation notebooks and the report even when their inputs match their locks (never retrains a run)"
)


def _pipeline_args(p: argparse.ArgumentParser) -> None:
    """The options shared by ``study`` and ``ablation``."""
    p.add_argument("--design", type=_design, default="full", help=_DESIGN_HELP)
    p.add_argument(
        "--dry-run", action="store_true", help="print what would be trained and what is up to date, then stop"
    )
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
    p.add_argument("--force", action="store_true", help=_FORCE_HELP)


def cmd_train(args: argparse.Namespace) -> int:
    overrides = dict(parse_override(o) for o in args.overrides)
    if args.episodes is not None:
        overrides["episodes"] = args.episodes
    cfg = load_config(args.variant, args.seed, overrides)
    from study import schedule  # after the config checks: a typo is reported without importing torch

    out, scratch = schedule.train_target(cfg, args.out, args.results)
    where = design.rel_path(out)
    name = f"{cfg.variant} seed {cfg.seed}"
    if scratch:
        print(f"{name}: not a run of the full design ({scratch}): writing to {where}, git-ignored", file=sys.stderr)
    result = schedule.train_into(cfg, out, force=args.force, progress=not args.no_progress, resume=not args.no_resume)
    if result is None:
        print(f"{name}: up to date in {where} (complete, same config and training code); nothing trained")
        return 0
    last = result.evals[-1]
    print(
        f"{name}: final success {last['success_rate']:.2f} after {last['episode']} episodes, "
        f"{result.wall_s:.0f} s -> {where}"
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


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM (``kill <pid>``) stops the block as Ctrl-C does: the running jobs end, finished runs are kept and the
    study log's row says interrupted. Without it a SIGTERM ends this process alone and its jobs train on."""

    def interrupt(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def cmd_study(args: argparse.Namespace) -> int:
    from study import schedule

    d = schedule.resolve_design(args.design, args.results)
    if args.dry_run:
        group = schedule.resolve_group_size(args.executor, args.group)
        print(schedule.describe_dry_run(d, schedule.plan(d), group, force=args.force))
        return 0
    try:
        with sigterm_as_interrupt():
            result = schedule.run_study(
                d, args.jobs, args.executor, progress=not args.no_progress, group=args.group, force=args.force
            )
    except KeyboardInterrupt:
        print(INTERRUPTED, file=sys.stderr)
        return 130
    print(result.summary())
    return result.exit_code


def cmd_ablation(args: argparse.Namespace) -> int:
    from study import schedule

    d = schedule.resolve_design(args.design, args.results)
    names = schedule.ablation_variants(d)
    if args.variant is None:
        raise ConfigError(
            f"name the variant: python -m study ablation <variant> (make ablation NAME=<variant>); the variants of "
            f"the {d.name} design: {', '.join(names)}"
        )
    if args.variant != design.BASE_VARIANT and not design.variant_file(args.variant).exists():
        raise ConfigError(
            f"unknown variant {args.variant!r}{design.did_you_mean(args.variant, names)}; the variants of the "
            f"{d.name} design: {', '.join(names)}"
        )
    if args.dry_run:
        group = schedule.resolve_group_size(args.executor, args.group)
        states = schedule.plan(d, [design.BASE_VARIANT, args.variant])
        print(schedule.describe_dry_run(d, states, group, ablation=args.variant, force=args.force))
        return 0
    try:
        with sigterm_as_interrupt():
            result = schedule.run_ablation(
                d,
                args.variant,
                args.jobs,
                args.executor,
                progress=not args.no_progress,
                group=args.group,
                force=args.force,
            )
    except KeyboardInterrupt:
        print(INTERRUPTED, file=sys.stderr)
        return 130
    print(result.summary())
    if result.exit_code == 0:
        print(f"ablation notebook: {schedule.ablation_job(d, args.variant).output}")
    return result.exit_code


def _existing_root(results: Path | None) -> Path | None:
    """``--results`` of a command that only reads runs: it must exist (a command that trains may create one)."""
    if results is not None and not results.is_dir():
        raise ConfigError(
            f"results root {results} does not exist: --results names a folder holding runs/<variant>/seed-<seed>/ "
            "(default: the design's)"
        )
    return results


def cmd_report(args: argparse.Namespace) -> int:
    from study import schedule
    from study.analysis.load import StudyIncomplete

    d = schedule.resolve_design(args.design, _existing_root(args.results))
    why = "forced (--force)" if args.force else schedule.report_stale_reason(d, args.allow_partial, args.reps)
    if not why:
        print(f"report: {d.report_dir / 'REPORT.md'} is up to date (its inputs match its lock; --force rebuilds it)")
        return 0
    print(f"report: building {d.report_dir} ({why})", file=sys.stderr)
    try:
        notebook, html = schedule.render_report(d, allow_partial=args.allow_partial, reps=args.reps)
    except StudyIncomplete as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"report: {d.report_dir / 'REPORT.md'} (notebook {notebook}, HTML {html})")
    return 0


def cmd_stages(args: argparse.Namespace) -> int:
    from study import schedule, stages

    d = schedule.resolve_design(args.design, _existing_root(args.results))
    stages.run_stages(d, only=tuple(args.only or stages.STAGES), jobs=args.jobs or os.cpu_count() or 1)
    return 0


def cmd_play(args: argparse.Namespace) -> int:
    if args.render is not None and args.render.suffix.lower() != ".gif":
        raise ConfigError(f"--render writes a GIF: give a path ending in .gif, got {str(args.render)!r}")
    from study.play import locate_run, play, write_gif

    folder = args.run or locate_run(args.results or design.FULL.results_root, args.variant, args.seed).path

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
