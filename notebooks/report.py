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
# REPORT.html is this notebook with the code and the cells tagged `notebook-only` hidden (and, when the report has
# an appendix page, the cell tagged `appendix`, which is REPORT-appendix.html).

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
from IPython.display import display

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
#
# REPORT.md, then (in the cell tagged `appendix`, which alone makes REPORT-appendix.html) REPORT-appendix.md when
# the report has one; every figure and GIF is embedded (`study.analysis.report.page_outputs`).

# %%
from study.analysis.report import APPENDIX_PAGE, page_outputs

for output in page_outputs(report):
    display(output, raw=True)

# %% tags=["appendix"]
if (report.parent / APPENDIX_PAGE).exists():
    for output in page_outputs(report.parent / APPENDIX_PAGE):
        display(output, raw=True)
