"""What a training-code version changes: retrain the first episodes of committed runs and compare them, value by
value, with the committed files.

``python -m study.prefix --episodes 100`` trains each variant's seed-42 run of the full design for its first 100
episodes (with the run's whole config: a schedule over the run, such as PER's beta, stays the run's own) and
compares its ``train.csv`` and ``evals.csv`` rows with the committed run's rows of those episodes, on the committed
files' columns (a column the new version adds is not compared). It writes one row per variant and file
(:data:`COLUMNS`): the rows compared, whether they are equal byte for byte, and where they are not the first row and
column that differ with both values, with the CPU and whether the numerics were pinned. With ``--first`` a run stops
at its first difference (what the pinned numerics change is found in a few episodes).

Run it as ``python -m study.prefix`` so that :func:`study.numerics.pin` runs before the libraries load;
``STUDY_PIN_NUMERICS=0`` compares unpinned.
"""

from __future__ import annotations

from study import numerics

numerics.pin()

import argparse  # noqa: E402
import csv  # noqa: E402
import io  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from study import design, runs  # noqa: E402
from study.config import TRAINING_CODE_VERSION, RunConfig  # noqa: E402

COLUMNS = (
    "variant",
    "seed",
    "file",
    "episodes",
    "rows_compared",
    "equal",
    "first_episode",
    "first_column",
    "committed",
    "retrained",
    "pinned",
    "code_version",
    "cpu",
)
"""One row per variant and file: ``equal`` is true when every compared row holds the committed values (byte for
byte on the committed columns); else ``first_episode``/``first_column`` name the first differing value (row-major,
the committed column order), ``committed``/``retrained`` hold both."""
FILES = ("evals.csv", "train.csv")


def read_rows(text: str) -> tuple[list[str], list[list[str]]]:
    """(header, rows) of a CSV text, every value as its exact text."""
    reader = csv.reader(io.StringIO(text))
    header = next(reader)
    return header, [row for row in reader if row]


def first_difference(committed: str, retrained: str, episodes: int) -> dict[str, Any]:
    """Compare the rows of ``committed`` (a run file's text) up to episode ``episodes`` with ``retrained`` (the same
    file of the retrained prefix) on the committed columns: ``rows_compared``, ``equal`` and the first difference
    (``first_episode``, ``first_column``, ``committed``, ``retrained``; empty when equal). A committed column the
    retrained file lacks, or a row missing on either side, is a difference."""
    head, rows = read_rows(committed)
    new_head, new_rows = read_rows(retrained)
    ep = head.index("episode")
    rows = [r for r in rows if int(r[ep]) <= episodes]
    new_ep = new_head.index("episode")
    new_rows = [r for r in new_rows if int(r[new_ep]) <= episodes]
    where = {c: new_head.index(c) for c in head if c in new_head}
    out = {"rows_compared": min(len(rows), len(new_rows)), "equal": True}
    for c in head:
        if c not in where:
            return out | {"equal": False, "first_episode": "", "first_column": c, "committed": c, "retrained": ""}
    for old, new in zip(rows, new_rows, strict=False):
        for k, c in enumerate(head):
            if old[k] != new[where[c]]:
                return out | {
                    "equal": False,
                    "first_episode": old[ep],
                    "first_column": c,
                    "committed": old[k],
                    "retrained": new[where[c]],
                }
    if len(rows) != len(new_rows):
        short = rows if len(rows) < len(new_rows) else new_rows
        longer = new_rows if short is rows else rows
        return out | {
            "equal": False,
            "first_episode": longer[len(short)][0],
            "first_column": "episode",
            "committed": "" if short is rows else longer[len(short)][0],
            "retrained": "" if short is new_rows else longer[len(short)][0],
        }
    return out | {"first_episode": "", "first_column": "", "committed": "", "retrained": ""}


def retrain_prefix(cfg: RunConfig, episodes: int, committed: dict[str, str], first: bool = False) -> dict[str, str]:
    """The texts of ``evals.csv`` and ``train.csv`` of ``cfg``'s run after ``episodes`` episodes (its whole config
    kept). With ``first``, training stops at the first episode whose rows differ from ``committed`` (file -> text).
    A Stable-Baselines3 config is trained for ``episodes`` episodes (nothing of its first episodes depends on the
    run's length) into a temporary folder."""
    if cfg.implementation == "sb3":
        from dataclasses import replace

        from study import sb3

        with tempfile.TemporaryDirectory() as tmp:
            sb3.train_run(replace(cfg, episodes=episodes), Path(tmp) / "run", progress=False, resume=False)
            return {name: (Path(tmp) / "run" / name).read_text() for name in FILES}
    from study.train import Trainer

    trainer = Trainer(cfg)
    trainer.timed_evaluate()  # the evaluation before training, as a run session does
    texts: dict[str, str] = {}
    while trainer.episode < episodes:
        trainer.step_episode()
        texts = {"evals.csv": trainer.evals_bytes().decode(), "train.csv": trainer.train_bytes().decode()}
        if first and any(not first_difference(committed[f], texts[f], trainer.episode)["equal"] for f in FILES):
            break
    return texts


def check(
    variants: Sequence[str], seed: int, episodes: int, results: Path, first: bool = False, keep: Path | None = None
) -> list[dict[str, Any]]:
    """One row of :data:`COLUMNS` per variant and file: the committed run ``results/runs/<variant>/seed-<seed>``
    against its first ``episodes`` episodes retrained by this code (their files also written under ``keep``, as
    ``keep/runs/<variant>/seed-<seed>/``, when given: another version's code compares against them)."""
    from study import schedule

    d = schedule.resolve_design("full", results)
    state = numerics.in_force()
    out = []
    for v in variants:
        folder = design.run_dir(results, v, seed)
        committed = {f: (folder / f).read_text() for f in FILES}
        cfg = schedule.run_config(d, v, seed)
        texts = retrain_prefix(cfg, episodes, committed, first)
        if keep is not None:
            for f in FILES:
                out_file = design.run_dir(keep, v, seed) / f
                out_file.parent.mkdir(parents=True, exist_ok=True)
                runs.atomic_write_bytes(out_file, texts[f].encode())
        shown = min(episodes, max((int(r[0]) for r in read_rows(texts["train.csv"])[1]), default=0))
        for f in FILES:
            row = {"variant": v, "seed": seed, "file": f, "episodes": shown}
            row |= first_difference(committed[f], texts[f], shown)
            row |= {"pinned": state["pinned"], "code_version": TRAINING_CODE_VERSION, "cpu": numerics.cpu_model()}
            out.append(row)
            print(
                f"{v} {f}: {'equal' if row['equal'] else 'differs'} over {row['rows_compared']} rows"
                + ("" if row["equal"] else f", first at episode {row['first_episode']} column {row['first_column']}"),
                file=sys.stderr,
                flush=True,
            )
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m study.prefix", description=__doc__.split("\n\n")[0])
    p.add_argument("--variants", nargs="*", default=None, help="variants with committed runs (default: all of them)")
    p.add_argument("--seed", type=int, default=42, help="the run seed (default: 42)")
    p.add_argument("--episodes", type=int, default=100, help="episodes retrained (default: 100)")
    p.add_argument("--first", action="store_true", help="stop each run at its first difference")
    p.add_argument("--results", type=Path, default=design.REPO_ROOT / "results", help="the committed results root")
    p.add_argument("--keep", type=Path, default=None, help="also write the retrained files under KEEP/runs/")
    p.add_argument("--out", type=Path, required=True, help="the CSV written (one row per variant and file)")
    args = p.parse_args(argv)
    variants = args.variants or sorted(
        f.parent.name for f in (args.results / "runs").glob(f"*/seed-{args.seed}") if (f / "run.json").is_file()
    )
    rows = check(variants, args.seed, args.episodes, args.results, args.first, args.keep)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(COLUMNS), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    runs.atomic_write_bytes(args.out, buf.getvalue().encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
