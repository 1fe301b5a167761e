# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python (sac-her)
#     language: python
#     name: sac-her
# ---

# %% [markdown] tags=["notebook-only"]
# # The study's report
#
# Writes `report/` (REPORT.md, figures, data) from the run outputs of a design with
# `study.analysis.report.write_report`, then shows what it wrote. Every number and verdict comes from package
# code (`study/analysis/`); this notebook only calls and displays. No model is loaded and no simulator runs: the
# report rebuilds from the runs' files and what the pipeline stages (`python -m study stages`) wrote next to them.
# REPORT.html is this notebook with the code and the cells tagged `notebook-only` hidden.

# %% tags=["parameters"]
design = "smoke"  # study design: "full" or "smoke"
results_root = None  # another results root (None: the design's)
report_dir = None  # another report folder (None: the design's, or <results_root>/report)
allow_partial = False  # build a PARTIAL report when runs are missing or rejected (else stop with the list)
reps = None  # bootstrap resamples (None: the design's, 50,000 full / 200 smoke)

# %% tags=["notebook-only"]
from study import numerics

numerics.pin()  # first, before numpy/torch/mujoco load: the CPU kernels of pinned runs (study.numerics)

import dataclasses
import warnings
from pathlib import Path

import matplotlib

warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm.auto without ipywidgets

matplotlib.use("Agg")  # the report's figures are files; none is shown inline
from IPython.display import Markdown, display

from study import design as design_mod
from study.analysis.report import write_report

study_design = design_mod.get_design(design)
if results_root is not None:
    root = Path(results_root).resolve()
    study_design = dataclasses.replace(study_design, results_root=root, report_dir=root / "report")
if report_dir is not None:
    study_design = dataclasses.replace(study_design, report_dir=Path(report_dir).resolve())
report = write_report(study_design, allow_partial=allow_partial, reps=reps)
print(f"built {design_mod.rel_path(report)}")

# %% [markdown] tags=["notebook-only"]
# ## The report, with its figures

# %%
import base64
import html
import re

from IPython.display import HTML


def image(path: Path, alt: str) -> HTML:
    """The PNG embedded in the page, with its alt text (the Markdown's image description)."""
    data = base64.b64encode(path.read_bytes()).decode()
    return HTML(f'<img src="data:image/png;base64,{data}" alt="{html.escape(alt)}" width="900">')


chunk: list[str] = []
for line in report.read_text().splitlines():
    m = re.fullmatch(r"!\[(.*)\]\((figures/.+\.png)\)", line.strip())
    if m:
        display(Markdown("\n".join(chunk)))
        chunk = []
        display(image(report.parent / m.group(2), m.group(1)))
    else:
        chunk.append(line)
display(Markdown("\n".join(chunk)))
