"""The pilot of the mechanism arms: does each manipulation move what it says it moves?

``python -m study.pilot`` trains the pilot design (``designs/pilot.toml``: every mechanism arm and its baselines,
one seed, 300 episodes) where its runs are missing, and writes, for every declared comparison that judges the
mechanism's accounts (those with ``accounts`` in ``designs/comparisons.toml``), each of its ``moved`` and ``held``
train.csv diagnostics: the late mean (last 100 episodes) of the arm and of its baseline and the check by
:data:`RULE`, and each run's success at its last evaluation. One seed cannot give an interval: the pilot shows
that a manipulation is in force and of the intended size, not what it does to the oscillation.

A pilot design may state pass rules (``[[pass_rule]]``, :class:`study.design.PassRule`), written before its runs:
each names a variant, an evals.csv metric, a level and an episode by which the run must reach it, and optionally a
fallback variant piloted instead when the rule fails. The fallbacks are trained only then (after the other runs);
:func:`judge_pass_rules` judges every rule on the runs there are, written to ``pass_rules.csv`` and the page.
"""

from __future__ import annotations

from study import numerics

numerics.pin()

import argparse  # noqa: E402
import io  # noqa: E402
import math  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import pandas as pd  # noqa: E402

from study import design, runs  # noqa: E402
from study.analysis.comparisons import LATE_EPISODES, late_means  # noqa: E402

RULE = (
    "a moved diagnostic passes when the arm's late mean differs from its baseline's by more than the diagnostic's "
    "held tolerance ([rules.held_tolerance] of the comparisons file; the behaviour's entropy takes the policy "
    "entropy's, a reward-0 share the relabeled share's); a held diagnostic passes when it differs by at most that "
    "tolerance. A collection arm's behaviour entropy is also matched against the behaviour entropy of the variant "
    "its schedule is taken from (the schedule file entropy_<variant>.csv): it passes within the policy entropy's "
    "tolerance, the level of the collection factor the arm is meant to share with that variant; and against the "
    "schedule itself, read at the same episodes of the run by the fraction of the run (whether the scaled behaviour "
    "meets its target; a pilot shorter than the schedule's runs reads the schedule's later episodes), within the "
    "same tolerance"
)
TOLERANCE_OF = {
    "behaviour_entropy": "entropy",
    "relabeled_reward0_frac": "relabeled_frac",
    "sample_age_p90": "sample_age_p90",
}
"""A diagnostic without a tolerance of its own takes the tolerance of this one (same unit)."""
COLUMNS = (
    "variant",
    "baseline",
    "question",
    "diagnostic",
    "role",
    "variant_mean",
    "baseline_mean",
    "difference",
    "tolerance",
    "passes",
)


def checks(d: design.Design, late: pd.DataFrame) -> pd.DataFrame:
    """One row per comparison of ``d`` with ``accounts`` and per moved or held diagnostic, then one per collection
    arm matched against its schedule's source (:data:`COLUMNS`), by :data:`RULE`. ``late``:
    :func:`study.analysis.comparisons.late_means` of the design's runs (one per variant). In a design with pass
    rules, a comparison whose arm or baseline has no run (a fallback that was not piloted) has no rows."""
    tol = d.rules.held_tolerance
    rows = []
    ran = set(late["variant"]) if "variant" in late else set()
    for c in d.comparisons:
        if not getattr(c, "accounts", None):
            continue
        if d.pass_rules and not {c.variant, c.baseline} <= ran:  # a fallback that was not piloted has no checks
            continue
        for role, diags in (("moved", c.moved), ("held", c.held)):
            for diag in diags:
                x = late.loc[late["variant"] == c.variant, diag].mean() if diag in late else math.nan
                y = late.loc[late["variant"] == c.baseline, diag].mean() if diag in late else math.nan
                t = tol.get(diag, tol.get(TOLERANCE_OF.get(diag, ""), math.nan))
                diff = x - y
                if not (math.isfinite(diff) and math.isfinite(t)):
                    ok = False
                else:
                    ok = abs(diff) > t if role == "moved" else abs(diff) <= t
                rows.append(
                    {
                        "variant": c.variant,
                        "baseline": c.baseline,
                        "question": c.question,
                        "diagnostic": diag,
                        "role": role,
                        "variant_mean": x,
                        "baseline_mean": y,
                        "difference": diff,
                        "tolerance": t,
                        "passes": ok,
                    }
                )
    for v in d.variants:  # each collection arm against the variant whose schedule it collects on
        cfg = schedule_config(d, v)
        stem = Path(cfg.behaviour_entropy_schedule).stem if cfg.behaviour_entropy_schedule else ""
        source = stem.removeprefix("entropy_")
        if not stem.startswith("entropy_") or source not in d.variants or "behaviour_entropy" not in late:
            continue
        x, y = (late.loc[late["variant"] == name, "behaviour_entropy"].mean() for name in (v, source))
        t = tol.get("entropy", math.nan)
        for baseline, question, role, ref in (
            (source, "the collection level: the schedule's source", "matched", y),
            (
                stem,
                "the collection level: the schedule at the same fractions of the run",
                "scheduled",
                scheduled_mean(cfg),
            ),
        ):
            rows.append(
                {
                    "variant": v,
                    "baseline": baseline,
                    "question": question,
                    "diagnostic": "behaviour_entropy",
                    "role": role,
                    "variant_mean": x,
                    "baseline_mean": ref,
                    "difference": x - ref,
                    "tolerance": t,
                    "passes": bool(math.isfinite(x - ref) and abs(x - ref) <= t),
                }
            )
    return pd.DataFrame(rows, columns=list(COLUMNS))


PASS_COLUMNS = (
    "variant",
    "seed",
    "metric",
    "at_least",
    "by_episode",
    "best",
    "first_reached",
    "last_episode",
    "outcome",
    "decides",
)
"""The columns of ``pass_rules.csv``: one row per pass rule and seed (:func:`judge_pass_rules`)."""


def judge(rule: design.PassRule, evals: pd.DataFrame | None) -> dict[str, Any]:
    """One run's outcome under ``rule``: ``evals`` (its evals.csv, or None when the run is missing or incomplete).

    ``best``: the largest ``metric`` at the evaluations at or before ``by_episode``; ``first_reached``: the first
    such evaluation's episode with ``metric >= at_least`` (None if none); ``outcome``: 'passes' when there is one,
    'fails' when there is none and the run was evaluated at ``by_episode`` (or later), 'not trained' without a
    complete run (and 'incomplete' when its evaluations stop before ``by_episode``); ``decides``: the rule's
    ``passed`` or ``failed`` text."""
    out: dict[str, Any] = {"best": math.nan, "first_reached": None, "last_episode": None, "decides": ""}
    if evals is None or evals.empty:
        return out | {"outcome": "not trained"}
    within = evals[evals["episode"] <= rule.by_episode]
    values = within[rule.metric].astype(float)
    reached = within.loc[values >= rule.at_least, "episode"]
    out["best"] = float(values.max()) if len(values) else math.nan
    out["last_episode"] = int(evals["episode"].max())
    if len(reached):
        return out | {"first_reached": int(reached.iloc[0]), "outcome": "passes", "decides": rule.passed}
    if out["last_episode"] < rule.by_episode:
        return out | {"outcome": "incomplete"}
    return out | {"outcome": "fails", "decides": rule.failed}


def complete_evals(d: design.Design, variant: str, seed: int) -> pd.DataFrame | None:
    """The evals.csv of run (``variant``, ``seed``) of ``d`` when the run is complete, else None."""
    folder = design.run_dir(d.results_root, variant, seed)
    if not (folder / "run.json").is_file() or not runs.RunFolder(folder).read_meta().get("complete"):
        return None
    return pd.read_csv(folder / "evals.csv")


def judge_pass_rules(d: design.Design) -> pd.DataFrame:
    """Every pass rule of ``d`` on each of its variant's seeds (:data:`PASS_COLUMNS`, :func:`judge`). A fallback
    that was not trained because the rule it stands in for passed says so in ``decides``."""
    rows = []
    stands_in = {r.fallback: r.variant for r in d.pass_rules if r.fallback}
    for rule in d.pass_rules:
        for seed in d.seeds_of(rule.variant):
            row = {
                "variant": rule.variant,
                "seed": seed,
                "metric": rule.metric,
                "at_least": rule.at_least,
                "by_episode": rule.by_episode,
            } | judge(rule, complete_evals(d, rule.variant, seed))
            if row["outcome"] == "not trained" and rule.variant in stands_in:
                row["decides"] = f"piloted only if {stands_in[rule.variant]} fails its rule"
            rows.append(row)
    table = pd.DataFrame(rows, columns=list(PASS_COLUMNS))
    return table.astype({"first_reached": "Int64", "last_episode": "Int64"})


def fallbacks_due(d: design.Design, table: pd.DataFrame) -> list[str]:
    """The fallback variants whose rule's variant failed (on some seed) in ``table`` (:func:`judge_pass_rules`)."""
    failed = set(table.loc[table["outcome"] == "fails", "variant"]) if len(table) else set()
    return [r.fallback for r in d.pass_rules if r.fallback and r.variant in failed]


def pass_markdown(table: pd.DataFrame) -> str:
    """The pass rules' section of the pilot's page: a row per rule and seed of ``table`` (:func:`judge_pass_rules`)."""
    out = io.StringIO()
    out.write("## Pass rules\n\nStated in the design file before the pilot ran; a rule passes when some evaluation at ")
    out.write("or before its episode reaches its level.\n\n")
    out.write("| run | rule | best by then | first reached | last evaluation | outcome | decides |\n")
    out.write("|---|---|---|---|---|---|---|\n")
    for r in table.itertuples():
        best = "" if not math.isfinite(r.best) else f"{r.best:.2f}"
        first = "" if pd.isna(r.first_reached) else f"episode {int(r.first_reached)}"
        last = "" if pd.isna(r.last_episode) else str(int(r.last_episode))
        out.write(
            f"| `{r.variant}` seed {r.seed} | {r.metric} >= {r.at_least:g} by episode {r.by_episode} | {best} | "
            f"{first} | {last} | **{r.outcome}** | {r.decides} |\n"
        )
    return out.getvalue()


def scheduled_mean(cfg: Any, last: int = LATE_EPISODES) -> float:
    """The mean of the run config ``cfg``'s behaviour entropy schedule over the run's last ``last`` episodes,
    read by the fraction of the run as the arm reads it (:func:`agents.behaviour.schedule_value`)."""
    from agents.behaviour import schedule_value
    from study.config import schedule_path
    from study.entropy_schedule import read_schedule

    values = read_schedule(schedule_path(cfg))
    n = cfg.episodes
    return float(sum(schedule_value(values, e, n) for e in range(max(1, n - last + 1), n + 1)) / min(last, n))


def schedule_config(d: design.Design, variant: str) -> Any:
    """The run config of ``variant`` in ``d`` (seed 42): where its behaviour entropy schedule is named."""
    from study.config import load_config

    return load_config(variant, 42, d.overrides)


def read_runs(d: design.Design) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(train.csv rows, the last evaluation) of every complete run of ``d``, with ``variant`` and ``seed``."""
    trains, finals = [], []
    for v, s in d.runs():
        folder = design.run_dir(d.results_root, v, s)
        if not (folder / "run.json").is_file() or not runs.RunFolder(folder).read_meta().get("complete"):
            continue
        t = pd.read_csv(folder / "train.csv").assign(variant=v, seed=s)
        e = pd.read_csv(folder / "evals.csv")
        trains.append(t)
        finals.append(
            {"variant": v, "seed": s, "episode": int(e["episode"].iloc[-1]), "success": e["success_rate"].iloc[-1]}
        )
    return (pd.concat(trains, ignore_index=True) if trains else pd.DataFrame()), pd.DataFrame(finals)


def markdown(table: pd.DataFrame, finals: pd.DataFrame, d: design.Design) -> str:
    """The pilot's page: the rule, the checks and the runs' last successes."""

    def num(x: Any) -> str:
        return "" if not isinstance(x, float) or not math.isfinite(x) else f"{x:.4g}"

    out = io.StringIO()
    out.write(f"Design `{d.name}`: {d.description}. Rule: {RULE}.\n\n")
    out.write("| arm | baseline | diagnostic | role | arm | baseline | difference | tolerance | passes |\n")
    out.write("|---|---|---|---|---|---|---|---|---|\n")
    for r in table.itertuples():
        out.write(
            f"| `{r.variant}` | `{r.baseline}` | {r.diagnostic} | {r.role} | {num(r.variant_mean)} | "
            f"{num(r.baseline_mean)} | {num(r.difference)} | {num(r.tolerance)} | {'yes' if r.passes else '**no**'} |\n"
        )
    out.write(f"\n{int(table['passes'].sum())} of {len(table)} checks pass.\n\n")
    out.write("| run | last evaluation | success |\n|---|---|---|\n")
    for r in finals.itertuples():
        out.write(f"| `{r.variant}` seed {r.seed} | {r.episode} | {r.success:.2f} |\n")
    return out.getvalue()


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m study.pilot", description=__doc__.split("\n\n")[0])
    p.add_argument("--design", default="pilot", help="the pilot design (default: pilot)")
    p.add_argument("--results", type=Path, default=None, help="another results root (default: the design's)")
    p.add_argument("--jobs", type=int, default=2, help="training jobs (default: 2)")
    p.add_argument("--no-train", action="store_true", help="only report the runs already there")
    args = p.parse_args(argv)
    from study import schedule

    d = schedule.resolve_design(args.design, args.results)

    def train(variants: list[str]) -> None:
        states = schedule.plan(d, variants)
        size = max(1, math.ceil(sum(s.todo for s in states) / args.jobs))
        schedule.train_missing(d, states, schedule.make_executor("local", args.jobs), group_size=size)

    fallbacks = {r.fallback for r in d.pass_rules if r.fallback}
    if not args.no_train:
        train([v for v in d.variants if v not in fallbacks])  # a fallback only once its rule's variant failed
        due = fallbacks_due(d, judge_pass_rules(d))
        if due:
            train(due)
    train_rows, finals = read_runs(d)
    wanted = {x for c in d.comparisons for x in (*c.moved, *c.held)} | {"behaviour_entropy"}
    table = checks(d, late_means(train_rows, sorted(wanted)))
    out = d.results_root / "pilot.csv"
    runs.atomic_write_bytes(out, table.to_csv(index=False, lineterminator="\n").encode())
    text = markdown(table, finals, d)
    if d.pass_rules:
        rules = judge_pass_rules(d)
        runs.atomic_write_bytes(
            d.results_root / "pass_rules.csv", rules.to_csv(index=False, lineterminator="\n").encode()
        )
        text += "\n" + pass_markdown(rules)
    runs.atomic_write_bytes(d.results_root / "pilot.md", text.encode())
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
